//! The cross streets: parked rows along both edges of every arm near the main street, and on
//! the arm the ego turns into (docs/simulator.md#ego-motion) rows all along it, traffic in both
//! directions, pedestrian groups and cyclists. Everything is placed in the main street's frame;
//! an arm runs along y at x = its intersection.

use std::f64::consts::{FRAC_PI_2, TAU};

use rand::Rng;

use super::motion::Mode;
use super::{Agent, Spawn, Spawner, lognormal};
use crate::kitti::ObjectClass;
use crate::sim::actors::{self, Body};
use crate::sim::geom::mix64;

pub(super) struct CrossStreet;

/// Parked vehicles along both edges of the arm `sgn` (±y) of the cross street at `xi`, from
/// |y| = `start` to `end`, each edge with the street's share of parked block sides.
fn cross_rows(s: &mut Spawn<'_>, xi: f64, sgn: f64, start: f64, end: f64) {
    let knobs = s.street.knobs;
    let cw = s.street.layout.cross_width;
    for edge in [-1.0f64, 1.0] {
        if !s.rng.random_bool(knobs.parking_block_share.max(0.5)) {
            continue;
        }
        let x = xi + edge * (0.5 * cw - 1.0);
        let mut u = start;
        while u < end {
            if !s.rng.random_bool(knobs.parked_occupancy) {
                u += s.rng.random_range(4.0..7.0);
                continue;
            }
            let class = s.vehicle_class();
            let (body, dims) = s.vehicle(class);
            let facing = if s.rng.random_bool(0.5) { 1.0 } else { -1.0 };
            let yaw = facing * FRAC_PI_2 + s.rng.random_range(-3f64..3.0).to_radians();
            let y = sgn * (u + 0.5 * dims[0]);
            let track = s.track(body, dims);
            let px = x + s.rng.random_range(-0.15..0.15);
            s.agents
                .push(Agent::new(track, px, y, yaw, 0.0, 0.0, Mode::Parked));
            u += dims[0] + s.rng.random_range(0.5..2.5);
        }
    }
}

impl Spawner for CrossStreet {
    fn spawn(&self, s: &mut Spawn<'_>) {
        let layout = s.street.layout;
        // Every arm of every intersection has parked rows along its edges near the main street
        // (seen from the side and at an angle as the ego approaches); the arm the ego turns
        // into has them all the way out.
        let start = layout.half_width + layout.sidewalk + 4.0;
        for xi in layout.intersections.clone() {
            for sgn in [-1.0f64, 1.0] {
                let end = match layout.ego_turn {
                    Some(t) if t.x == xi && t.sign == sgn => t.arm,
                    _ => start + s.rng.random_range(30.0..70.0),
                };
                cross_rows(s, xi, sgn, start, end);
            }
        }
        let Some(turn) = layout.ego_turn else {
            return;
        };
        let (xi, sgn, cw) = (turn.x, turn.sign, layout.cross_width);
        let knobs = s.street.knobs;
        // Moving traffic: one speed per direction, so that nobody drives through anybody.
        for dir_y in [-1.0f64, 1.0] {
            let lane_x = layout.cross_lane_x(xi, dir_y);
            let v = lognormal(s.rng, 7.0, 0.3).clamp(3.0, 12.0);
            let mut u = s.rng.random_range(0.0..30.0);
            while u < turn.arm + 100.0 {
                let class = s.vehicle_class();
                let (body, dims) = s.vehicle(class);
                let track = s.track(body, dims);
                let y = sgn * (start + u) - dir_y * 60.0;
                let yaw = dir_y * FRAC_PI_2;
                let mut a = Agent::new(track, lane_x, y, yaw, v, 0.0, Mode::Straight);
                a.turn_done = true;
                s.agents.push(a);
                u += 100.0 / knobs.vehicles_per_100m_lane * s.rng.random_range(0.6..1.6);
            }
        }
        // Cyclists at the right edge of each direction.
        let n = ((turn.arm - start) / 100.0 * knobs.cyclists_per_100m).round() as usize;
        for _ in 0..n {
            let dir_y = if s.rng.random_bool(0.5) { 1.0 } else { -1.0 };
            let x = xi + dir_y * (layout.cross_lane_width() - 0.6);
            let y = sgn * s.rng.random_range(start..turn.arm);
            let dims = actors::sample_dims(ObjectClass::Cyclist, s.rng);
            let body = Body::Cyclist {
                cloth: actors::sample_cloth(s.rng),
                frame: s.rng.random_range(0.2..0.4),
            };
            let v = lognormal(s.rng, 3.4, 0.3).clamp(2.0, 7.0);
            let track = s.track(body, dims);
            let mut a = Agent::new(track, x, y, dir_y * FRAC_PI_2, v, 0.0, Mode::Straight);
            a.turn_done = true;
            s.agents.push(a);
        }
        // Pedestrian groups on both sidewalks of the arm.
        if layout.sidewalk <= 0.0 {
            return;
        }
        let per_side = knobs.ped_groups_per_100m_side * (turn.arm - start) / 100.0;
        for side in [-1.0f64, 1.0] {
            let band = {
                let a = xi + side * (0.5 * cw + 0.4);
                let b = xi + side * (0.5 * cw + layout.sidewalk - 0.3);
                (a.min(b), a.max(b))
            };
            for g in 0..per_side.round() as usize {
                let y0 = sgn * s.rng.random_range(start..turn.arm);
                let size = s.rng.random_range(1..=3);
                let walking = s.rng.random_bool(0.45);
                let v = if walking {
                    s.rng.random_range(1.0..1.6)
                } else {
                    0.0
                };
                let base_yaw = if s.rng.random_bool(0.5) {
                    FRAC_PI_2
                } else {
                    -FRAC_PI_2
                };
                let seed = mix64(
                    s.street.params.seed,
                    0xc205 + g as u64 + (side > 0.0) as u64 * 7919,
                );
                for m in 0..size {
                    let dims = actors::sample_dims(ObjectClass::Pedestrian, s.rng);
                    let body = Body::Pedestrian {
                        cloth: actors::sample_cloth(s.rng),
                        skin: 0.3,
                    };
                    let track = s.track(body, dims);
                    let px = (0.5 * (band.0 + band.1) + s.rng.random_range(-0.6..0.6))
                        .clamp(band.0, band.1);
                    let py = y0 + m as f64 * s.rng.random_range(0.6..1.2);
                    let yaw = if walking {
                        base_yaw
                    } else {
                        s.rng.random_range(-3.1..3.1)
                    };
                    let mut a =
                        Agent::new(track, px, py, yaw, v, 0.0, Mode::Walk { band, base_yaw });
                    a.state.pose.phase = s.rng.random_range(0.0..TAU);
                    a.group_seed = seed;
                    s.agents.push(a);
                }
            }
        }
    }
}
