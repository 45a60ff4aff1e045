//! Cyclists near the right edge of the traffic lanes, in both directions.

use std::f64::consts::PI;

use rand::Rng;

use super::motion::Mode;
use super::{Agent, Spawn, Spawner, lognormal};
use crate::kitti::ObjectClass;
use crate::sim::actors::{self, Body};

pub(super) struct Cyclists;

impl Spawner for Cyclists {
    fn spawn(&self, s: &mut Spawn<'_>) {
        let (x0, x1) = (s.street.x0, s.street.x1);
        let n = ((x1 - x0) / 100.0 * s.street.knobs.cyclists_per_100m).round() as usize;
        for _ in 0..n {
            let dir = if s.rng.random_bool(0.6) { 1.0 } else { -1.0 };
            let x = s.rng.random_range(x0..x1);
            s.cyclist_spots.push((x, dir));
        }
    }

    fn finish(&self, s: &mut Spawn<'_>) {
        let layout = s.street.layout;
        let edge = layout.lanes_each as f64 * layout.lane_width - 0.6;
        for (x, dir) in std::mem::take(&mut s.cyclist_spots) {
            let a = rider(s, x, -dir * edge, dir);
            s.agents.push(a);
        }
    }
}

/// A rider at (x, y) travelling `dir`. 12 % stand still, and they wait off the carriageway at the
/// sidewalk's edge (where there is one), not in the lane where traffic would queue behind them.
fn rider(s: &mut Spawn<'_>, x: f64, y: f64, dir: f64) -> Agent {
    let dims = actors::sample_dims(ObjectClass::Cyclist, s.rng);
    let body = Body::Cyclist {
        cloth: actors::sample_cloth(s.rng),
        frame: s.rng.random_range(0.2..0.4),
    };
    let stopped = s.rng.random_bool(0.12);
    let v = if stopped {
        0.0
    } else {
        lognormal(s.rng, 3.4, 0.3).clamp(2.0, 7.0)
    };
    let layout = s.street.layout;
    let y = if stopped && layout.sidewalk > 0.0 {
        y.signum() * (layout.half_width + 0.6)
    } else {
        y
    };
    let yaw = if dir > 0.0 { 0.0 } else { PI };
    let track = s.track(body, dims);
    let mut a = Agent::new(track, x, y, yaw, v, dir, Mode::Lane { lane_y: y });
    a.v_cruise = if stopped { 0.0 } else { v };
    a
}
