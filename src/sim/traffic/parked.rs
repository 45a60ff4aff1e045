//! Parked rows: vehicles along the parking lanes of a share of the block sides, and the stalls
//! of the parking lots behind the sidewalks (perpendicular or angled to the road).

use std::f64::consts::PI;

use crate::kitti::ObjectClass;
use crate::sim::scene::Lot;

use rand::Rng;

use super::motion::Mode;
use super::{Agent, Spawn, Spawner};

pub(super) struct ParkedRows;

impl Spawner for ParkedRows {
    fn spawn(&self, s: &mut Spawn<'_>) {
        let layout = s.street.layout;
        for side in 0..2 {
            s.park_blocks[side] = (0..=layout.intersections.len())
                .map(|_| {
                    layout.parking > 0.0 && s.rng.random_bool(s.street.knobs.parking_block_share)
                })
                .collect();
        }
        if layout.parking > 0.0 {
            for side in [-1.0f64, 1.0] {
                row(s, side);
            }
        }
        for lot in layout.lots.clone() {
            fill_lot(s, &lot);
        }
    }
}

/// The stalls of one lot, each taken with the street's parking occupancy; cars nose in or back
/// in, so the street sees them from the side, the front or the rear at an angle.
fn fill_lot(s: &mut Spawn<'_>, lot: &Lot) {
    let occupancy = s.street.knobs.parked_occupancy.max(0.6);
    let spacing = Lot::STALL / lot.angle.sin();
    let depth = lot.row_depth();
    for r in 0..lot.rows {
        let y = lot.side * (lot.near + 0.5 * depth + r as f64 * (depth + Lot::AISLE));
        // The stall axis points away from the road; angled stalls lean the way traffic arrives.
        let away = lot.side * lot.angle;
        let mut x = lot.x0 + 0.5 * spacing;
        while x < lot.x1 - 0.5 * spacing {
            if s.rng.random_bool(occupancy) {
                let class = if s.rng.random_bool(0.88) {
                    ObjectClass::Car
                } else {
                    ObjectClass::Van
                };
                let (body, dims) = s.vehicle(class);
                let nose_in = s.rng.random_bool(0.7);
                let yaw = crate::geometry::wrap_angle(
                    away + if nose_in { 0.0 } else { PI }
                        + s.rng.random_range(-3f64..3.0).to_radians(),
                );
                let track = s.track(body, dims);
                s.agents
                    .push(Agent::new(track, x, y, yaw, 0.0, 0.0, Mode::Parked));
            }
            x += spacing;
        }
    }
}

/// One side's row, from the start of the street to its end.
fn row(s: &mut Spawn<'_>, side: f64) {
    let (layout, knobs) = (s.street.layout, s.street.knobs);
    let mut x = s.street.x0;
    while x < s.street.x1 {
        if layout.in_intersection(x, 6.0) || !s.parked_block(side, x) {
            x += 3.0;
            continue;
        }
        if !s.rng.random_bool(knobs.parked_occupancy) {
            x += s.rng.random_range(4.0..7.0);
            continue;
        }
        let class = s.vehicle_class();
        let (body, dims) = s.vehicle(class);
        // The right side parks with the traffic; the left side either way.
        let facing = if side < 0.0 || s.rng.random_bool(0.5) {
            0.0
        } else {
            PI
        };
        let yaw = facing + s.rng.random_range(-3f64..3.0).to_radians();
        let y = layout.parking_y(side) + s.rng.random_range(-0.2..0.2);
        let track = s.track(body, dims);
        let a = Agent::new(track, x + 0.5 * dims[0], y, yaw, 0.0, 0.0, Mode::Parked);
        s.agents.push(a);
        x += dims[0] + s.rng.random_range(0.5..2.5);
    }
}
