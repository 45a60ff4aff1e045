//! Motion modes: one step function per [`Mode`], then the shared kinematics and gait.

use std::f64::consts::{FRAC_PI_2, PI, TAU};

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::{Agent, Street};
use crate::geometry::wrap_angle;
use crate::sim::actors::Body;
use crate::sim::geom::mix64;
use crate::sim::scene::DT;
use crate::sim::sensor::sample_std_normal;

/// How an agent moves; modes hand over to one another (lane → turn → straight, cross → walk).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Mode {
    Parked,
    Lane {
        lane_y: f64,
    },
    Turn {
        target_yaw: f64,
        radius: f64,
        sign: f64,
    },
    Straight,
    /// Walking along `base_yaw` within `band`, the range of the coordinate across it (y when
    /// walking along x, x when walking along y).
    Walk {
        band: (f64, f64),
        base_yaw: f64,
    },
    /// Crossing the road: waiting at the curb until the ego is within `trigger` m (then it
    /// crosses in front of it), across to `target_y`, then walking on along the far sidewalk.
    Cross {
        target_y: f64,
        then_band: (f64, f64),
        then_yaw: f64,
        trigger: f64,
    },
}

impl Mode {
    /// Vehicle modes take their speed from the car-following acceleration.
    fn follows(&self) -> bool {
        matches!(self, Mode::Lane { .. } | Mode::Turn { .. } | Mode::Straight)
    }
}

/// Advances `a` by one frame at time `t` under acceleration `acc` (used by vehicle modes);
/// `ego_x` is where the ego is along the street.
pub(super) fn step(
    a: &mut Agent,
    acc: f64,
    street: &Street<'_>,
    t: f64,
    ego_x: f64,
    rng: &mut ChaCha8Rng,
) {
    match a.mode {
        Mode::Parked => parked(a),
        Mode::Lane { lane_y } => lane(a, lane_y, street, rng),
        Mode::Turn {
            target_yaw,
            radius,
            sign,
        } => turn(a, target_yaw, radius, sign),
        Mode::Straight => straight(a),
        Mode::Walk { band, base_yaw } => walk(a, band, base_yaw, t, rng),
        Mode::Cross {
            target_y,
            then_band,
            then_yaw,
            trigger,
        } => cross(a, target_y, then_band, then_yaw, trigger, ego_x),
    }
    // After the mode step: a vehicle that just began to turn still follows.
    if a.mode.follows() {
        a.state.v = (a.state.v + acc * DT).max(0.0);
    }
    integrate(a);
    gait(a);
}

fn parked(a: &mut Agent) {
    a.state.v = 0.0;
    a.state.omega = 0.0;
}

fn lane(a: &mut Agent, lane_y: f64, street: &Street<'_>, rng: &mut ChaCha8Rng) {
    brake_events(a, street, rng);
    maybe_turn(a, street, rng);
    // Lane keeping, with the turn rate a car's steering allows at this speed.
    let s = &mut a.state;
    let base = if a.dir > 0.0 { 0.0 } else { PI };
    let yaw_des = base + a.dir * (0.25 * (lane_y - s.y)).clamp(-0.15, 0.15);
    let max_rate = if s.v > 0.3 {
        (3.0 / s.v).min(0.52)
    } else {
        0.0
    };
    s.omega = (wrap_angle(yaw_des - s.yaw) / 0.6).clamp(-max_rate, max_rate);
}

/// Stop-and-go and sudden braking events.
fn brake_events(a: &mut Agent, street: &Street<'_>, rng: &mut ChaCha8Rng) {
    a.stop_timer -= DT;
    if a.stop_timer <= 0.0 {
        if a.v_des > 0.0
            && !street.highway()
            && rng.random_bool((street.knobs.braking_rate * DT).min(1.0))
        {
            a.v_des = 0.0;
            a.stop_timer = rng.random_range(2.0..8.0);
        } else {
            a.v_des = a.v_cruise;
        }
    }
}

/// Turning into a cross street at the next intersection (cars only, decided once per agent,
/// 30 m before its first intersection): the arc starts where it ends in the cross street's lane
/// for the new direction (right-hand traffic), radius 6–10 m to the right, 10–15 m to the left.
fn maybe_turn(a: &mut Agent, street: &Street<'_>, rng: &mut ChaCha8Rng) {
    let is_cyclist = matches!(a.track.body, Body::Cyclist { .. });
    if let Some((x_start, sign, radius)) = a.pending_turn {
        if a.dir * (a.state.x - x_start) >= 0.0 {
            a.pending_turn = None;
            a.mode = Mode::Turn {
                target_yaw: wrap_angle(a.state.yaw + sign * FRAC_PI_2),
                radius,
                sign,
            };
        }
        return;
    }
    let s = &a.state;
    let next = street
        .layout
        .intersections
        .iter()
        .copied()
        .find(|xi| (0.0..30.0).contains(&(a.dir * (*xi - s.x))));
    let Some(xi) = next else { return };
    if a.turn_done || is_cyclist || s.v <= 1.0 {
        return;
    }
    a.turn_done = true;
    if rng.random_bool(street.knobs.turn_probability) {
        let sign = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
        let radius = if sign > 0.0 {
            rng.random_range(10.0..15.0)
        } else {
            rng.random_range(6.0..10.0)
        };
        // Heading ±x turned by sign·90° travels along y in direction sign·dir.
        let lane_x = street.layout.cross_lane_x(xi, sign * a.dir);
        a.pending_turn = Some((lane_x - a.dir * radius, sign, radius));
        a.v_des = a.v_cruise.min(6.0);
    }
}

fn turn(a: &mut Agent, target_yaw: f64, radius: f64, sign: f64) {
    let s = &mut a.state;
    let rate = (s.v / radius).min(0.6);
    if wrap_angle(target_yaw - s.yaw).abs() <= rate * DT + 1e-3 {
        s.yaw = target_yaw;
        s.omega = 0.0;
        a.mode = Mode::Straight;
    } else {
        s.omega = sign * rate;
    }
}

fn straight(a: &mut Agent) {
    a.state.omega = 0.0;
}

/// Markov stop/go with 2–8 s dwell, shared per group through the group seed.
fn walk(a: &mut Agent, band: (f64, f64), base_yaw: f64, t: f64, rng: &mut ChaCha8Rng) {
    let s = &mut a.state;
    let key = mix64(a.group_seed, (t / 4.0) as u64);
    let moving = a.v_cruise > 0.0 && !key.is_multiple_of(5);
    a.v_des = if moving { a.v_cruise } else { 0.0 };
    s.v += (a.v_des - s.v).clamp(-1.5 * DT, 1.0 * DT);
    if moving {
        // The band is across the walking direction: in y along the main street, in x along a
        // cross street.
        let yc = 0.5 * (band.0 + band.1);
        let heading_noise = 0.25 * sample_std_normal(rng);
        let (lateral, sign) = if base_yaw.cos().abs() > 0.5 {
            (s.y, base_yaw.cos().signum())
        } else {
            (s.x, -base_yaw.sin().signum())
        };
        let toward = wrap_angle(base_yaw - s.yaw) * 0.8 + (yc - lateral) * 0.3 * sign;
        s.omega = (toward + heading_noise).clamp(-1.0, 1.0);
    } else {
        // Turning on the spot now and then.
        let turn = mix64(a.group_seed ^ 0x77, (t / 3.0) as u64);
        s.omega = if turn.is_multiple_of(7) { 0.6 } else { 0.0 };
    }
}

/// Straight across the road at a steady pace, then walking on along the far sidewalk.
fn cross(
    a: &mut Agent,
    target_y: f64,
    then_band: (f64, f64),
    then_yaw: f64,
    trigger: f64,
    ego_x: f64,
) {
    let s = &mut a.state;
    s.omega = 0.0;
    let ahead = s.x - ego_x;
    // Waiting at the curb (still on the start sidewalk) until the ego comes close.
    let on_start_side = s.y.signum() != target_y.signum() && s.y.abs() > target_y.abs() - 0.5;
    if on_start_side && !(0.0..trigger).contains(&ahead) && s.v == 0.0 {
        return;
    }
    s.v = 1.3;
    if (s.y - target_y).abs() < 0.3 {
        a.mode = Mode::Walk {
            band: then_band,
            base_yaw: then_yaw,
        };
        s.yaw = then_yaw;
    }
}

/// Unicycle kinematics over one frame.
fn integrate(a: &mut Agent) {
    let s = &mut a.state;
    s.yaw = wrap_angle(s.yaw + s.omega * DT);
    s.x += s.v * s.yaw.cos() * DT;
    s.y += s.v * s.yaw.sin() * DT;
}

/// Leg and pedal phase advance with the distance covered.
fn gait(a: &mut Agent) {
    let s = &mut a.state;
    match a.track.body {
        Body::Pedestrian { .. } => {
            s.pose.phase = (s.pose.phase + TAU * s.v / 1.4 * DT) % TAU;
            s.pose.swing = (s.v / 1.2).min(1.0);
        }
        Body::Cyclist { .. } => {
            s.pose.phase = (s.pose.phase + TAU * s.v / 5.0 * DT) % TAU;
            s.pose.swing = 1.0;
        }
        _ => {}
    }
}
