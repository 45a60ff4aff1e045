//! The sensor car: lane keeping, speed changes and the body motion the sweep sees.

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::follow::{EGO_LENGTH, Snapshot, idm};
use super::lognormal;
use crate::sim::scene::{DT, EgoState, Layout};
use crate::sim::sensor::sample_std_normal;

pub(super) struct Ego {
    pub state: EgoState,
    lane: f64,
    speed_median: f64,
    v_des: f64,
    /// Seconds until the next speed (and maybe lane) decision.
    timer: f64,
    /// The sequence's mounting pitch, about which the body pitches.
    seq_pitch: f64,
}

impl Ego {
    pub fn new(lane: f64, speed_median: f64, rng: &mut ChaCha8Rng) -> Ego {
        let seq_pitch = (-0.4 + 0.5 * sample_std_normal(rng))
            .clamp(-1.4, 0.8)
            .to_radians();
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
            lane,
            speed_median,
            v_des: speed_median,
            timer: rng.random_range(5.0..15.0),
            seq_pitch,
        }
    }

    /// Pitch, roll and bounce at time `t`.
    pub fn sway(&mut self, layout: &Layout, t: f64, rng: &mut ChaCha8Rng) {
        let e = &mut self.state;
        e.pitch =
            self.seq_pitch + 0.15f64.to_radians() * (1.3 * t).sin() * rng.random_range(0.5..1.0);
        e.roll = layout.camber.atan() * e.y.signum() + 0.1f64.to_radians() * (0.9 * t).sin();
        e.bounce = 0.01 * (std::f64::consts::TAU * 1.5 * t).sin() * (e.v / 5.0).min(1.0);
    }

    /// Follows the nearest agent ahead in the ego's lane.
    pub fn acceleration(&self, snapshot: &Snapshot) -> f64 {
        let e = &self.state;
        let lead = snapshot.leader(e.x, e.y, 1.0, EGO_LENGTH, None, false);
        idm(e.v, self.v_des, lead).clamp(-3.5, 2.0)
    }

    pub fn step(&mut self, acc: f64, layout: &Layout, rng: &mut ChaCha8Rng) {
        self.decide(layout, rng);
        let e = &mut self.state;
        e.v = (e.v + acc * DT).max(0.0);
        let yaw_des = (0.25 * (self.lane - e.y)).clamp(-0.12, 0.12);
        let max_rate = if e.v > 0.5 { (3.0 / e.v).min(0.5) } else { 0.0 };
        e.omega = ((yaw_des - e.yaw) / 0.6).clamp(-max_rate, max_rate);
        e.yaw += e.omega * DT;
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
                if layout.lanes_each > 1 && rng.random_bool(0.3) {
                    self.lane = layout.lane_y(1.0, rng.random_range(0..layout.lanes_each));
                }
            }
        }
    }
}
