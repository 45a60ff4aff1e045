//! The sensor car: lane keeping, speed changes, an optional turn into a cross street, and the
//! body motion the sweep sees.

use std::f64::consts::FRAC_PI_2;

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::follow::Snapshot;
use super::follow::idm;
use super::lognormal;
use crate::geometry::wrap_angle;
use crate::sim::scene::{DT, EgoState, Layout};
use crate::sim::sensor::sample_std_normal;

/// Lateral acceleration the ego allows itself in a turn (m/s²).
const TURN_LATERAL_ACC: f64 = 2.2;

/// A turn still ahead: start on the arc at `start_x`, end heading `target_yaw` in the cross
/// street's lane at x = `lane_x`.
#[derive(Debug, Clone, Copy)]
struct TurnPlan {
    start_x: f64,
    target_yaw: f64,
    sign: f64,
    radius: f64,
    lane_x: f64,
}

pub(super) struct Ego {
    pub state: EgoState,
    /// Heading of the street the ego drives along and a point on its lane's centre line.
    axis: f64,
    lane_point: [f64; 2],
    speed_median: f64,
    v_des: f64,
    /// Seconds until the next speed (and maybe lane) decision.
    timer: f64,
    /// The sequence's mounting pitch, about which the body pitches.
    seq_pitch: f64,
    pending: Option<TurnPlan>,
    turning: Option<TurnPlan>,
}

impl Ego {
    pub fn new(lane: f64, speed_median: f64, layout: &Layout, rng: &mut ChaCha8Rng) -> Ego {
        let seq_pitch = (-0.4 + 0.5 * sample_std_normal(rng))
            .clamp(-1.4, 0.8)
            .to_radians();
        let pending = layout.ego_turn.map(|t| {
            let lane_x = layout.cross_lane_x(t.x, t.sign);
            TurnPlan {
                start_x: lane_x - t.radius,
                target_yaw: t.sign * FRAC_PI_2,
                sign: t.sign,
                radius: t.radius,
                lane_x,
            }
        });
        Ego {
            state: EgoState {
                x: 0.0,
                y: lane,
                yaw: 0.0,
                v: speed_median,
                omega: 0.0,
                pitch: seq_pitch,
                roll: 0.0,
                bounce: 0.0,
            },
            axis: 0.0,
            lane_point: [0.0, lane],
            speed_median,
            v_des: speed_median,
            timer: rng.random_range(5.0..15.0),
            seq_pitch,
            pending,
            turning: None,
        }
    }

    /// Pitch, roll and bounce at time `t`.
    pub fn sway(&mut self, layout: &Layout, t: f64, rng: &mut ChaCha8Rng) {
        let on_main = self.axis == 0.0 && self.turning.is_none();
        let e = &mut self.state;
        e.pitch =
            self.seq_pitch + 0.15f64.to_radians() * (1.3 * t).sin() * rng.random_range(0.5..1.0);
        let camber = if on_main {
            layout.camber.atan() * e.y.signum()
        } else {
            0.0
        };
        e.roll = camber + 0.1f64.to_radians() * (0.9 * t).sin();
        e.bounce = 0.01 * (std::f64::consts::TAU * 1.5 * t).sin() * (e.v / 5.0).min(1.0);
    }

    /// Follows the nearest vehicle ahead along the ego's heading; slows down for a turn.
    pub fn acceleration(&self, snapshot: &Snapshot) -> f64 {
        let e = &self.state;
        let lead = snapshot.ego_leader(e.yaw);
        let mut v_des = self.v_des;
        let near_turn = self
            .pending
            .filter(|p| p.start_x - e.x < 35.0)
            .or(self.turning);
        if let Some(p) = near_turn {
            v_des = v_des.min((TURN_LATERAL_ACC * p.radius).sqrt());
        }
        idm(e.v, v_des, lead).clamp(-3.5, 2.0)
    }

    pub fn step(&mut self, acc: f64, layout: &Layout, rng: &mut ChaCha8Rng) {
        if self.turning.is_none() {
            self.decide(layout, rng);
        }
        if let Some(p) = self.pending
            && self.state.x >= p.start_x
        {
            self.turning = Some(p);
            self.pending = None;
        }
        let e = &mut self.state;
        e.v = (e.v + acc * DT).max(0.0);
        if let Some(p) = self.turning {
            let rate = e.v / p.radius;
            if wrap_angle(p.target_yaw - e.yaw).abs() <= rate * DT + 1e-3 {
                e.yaw = p.target_yaw;
                e.omega = 0.0;
                self.axis = p.target_yaw;
                self.lane_point = [p.lane_x, e.y];
                self.turning = None;
            } else {
                e.omega = p.sign * rate;
            }
        }
        if self.turning.is_none() {
            // Lane keeping along the street's axis: steer towards the lane centre line.
            let (s, c) = self.axis.sin_cos();
            let offset = -s * (e.x - self.lane_point[0]) + c * (e.y - self.lane_point[1]);
            let yaw_des = self.axis + (-0.25 * offset).clamp(-0.12, 0.12);
            let max_rate = if e.v > 0.5 { (3.0 / e.v).min(0.5) } else { 0.0 };
            e.omega = (wrap_angle(yaw_des - e.yaw) / 0.6).clamp(-max_rate, max_rate);
        }
        e.yaw = wrap_angle(e.yaw + e.omega * DT);
        e.x += e.v * e.yaw.cos() * DT;
        e.y += e.v * e.yaw.sin() * DT;
    }

    /// Now and then: stop for a while, or pick a new cruise speed and maybe a new lane.
    fn decide(&mut self, layout: &Layout, rng: &mut ChaCha8Rng) {
        self.timer -= DT;
        if self.timer <= 0.0 {
            if rng.random_bool(0.08) {
                self.v_des = 0.0;
                self.timer = rng.random_range(2.0..6.0);
            } else {
                self.v_des =
                    lognormal(rng, self.speed_median, 0.45).clamp(1.0, self.speed_median * 2.5);
                self.timer = rng.random_range(5.0..15.0);
                let turn_far = self.pending.is_none_or(|p| p.start_x - self.state.x > 80.0);
                if layout.lanes_each > 1 && rng.random_bool(0.3) && self.axis == 0.0 && turn_far {
                    self.lane_point[1] = layout.lane_y(1.0, rng.random_range(0..layout.lanes_each));
                }
            }
        }
    }
}
