//! Pedestrian groups on the sidewalks; some cross the road at an intersection.

use std::f64::consts::{FRAC_PI_2, PI, TAU};

use rand::Rng;

use super::motion::Mode;
use super::{Agent, Spawn, Spawner};
use crate::kitti::ObjectClass;
use crate::sim::actors::{self, Body};
use crate::sim::geom::mix64;

pub(super) struct PedestrianGroups;

impl Spawner for PedestrianGroups {
    fn spawn(&self, s: &mut Spawn<'_>) {
        let street = s.street;
        if street.layout.sidewalk <= 0.0 {
            return;
        }
        let per_100m = street.knobs.ped_groups_per_100m_side * 2.0;
        let n_groups = ((street.x1 - street.x0) / 100.0 * per_100m).round() as usize;
        let mut spots = Vec::with_capacity(n_groups);
        while spots.len() < n_groups {
            let x = s.rng.random_range(street.x0..street.x1);
            let side = if s.rng.random_bool(0.5) { 1.0 } else { -1.0 };
            // Few groups walk behind a parked row: KITTI's pedestrians are mostly in the open
            // (65 % fully visible), on squares, at crossings and where nobody parks.
            if s.parked_block(side, x) && !s.rng.random_bool(0.15) {
                continue;
            }
            spots.push((x, side));
        }
        // People waiting or walking at the corners of the intersections, where no car parks.
        let p_corner = if street.params.road == crate::sim::scene::RoadKind::City {
            0.5
        } else {
            0.3
        };
        for xi in street.layout.intersections.clone() {
            for dx in [-1.0f64, 1.0] {
                for side in [-1.0f64, 1.0] {
                    if s.rng.random_bool(p_corner) {
                        let x = xi
                            + dx * (0.5 * street.layout.cross_width + s.rng.random_range(0.5..4.0));
                        spots.push((x, side));
                    }
                }
            }
        }
        s.ped_spots.extend(spots);
    }

    fn finish(&self, s: &mut Spawn<'_>) {
        for (gi, (x, side)) in std::mem::take(&mut s.ped_spots).into_iter().enumerate() {
            let g = Group::new(s, gi, x, side);
            for m in 0..g.size {
                let a = g.member(s, m);
                s.agents.push(a);
            }
        }
    }
}

/// What the members of a group share.
struct Group {
    x: f64,
    side: f64,
    size: usize,
    /// The sidewalk's walkable y range on the group's side.
    band: (f64, f64),
    walking: bool,
    v: f64,
    base_yaw: f64,
    crossing: bool,
    /// Crossers step off the curb when the ego is this far (m) before them.
    trigger: f64,
    seed: u64,
}

impl Group {
    fn new(s: &mut Spawn<'_>, index: usize, x: f64, side: f64) -> Group {
        let layout = s.street.layout;
        let size = match s.rng.random_range(0..10) {
            0..=3 => 1,
            4..=6 => 2,
            7..=8 => 3,
            _ => 4,
        };
        let band = {
            let a = side * (layout.half_width + 0.4);
            let b = side * (layout.half_width + layout.sidewalk - 0.3);
            (a.min(b), a.max(b))
        };
        let walking = s.rng.random_bool(0.45);
        let v = if walking {
            s.rng.random_range(1.0..1.6)
        } else {
            0.0
        };
        let base_yaw = if s.rng.random_bool(0.5) { 0.0 } else { PI };
        let crossing = s.rng.random_bool(s.street.knobs.crossing_fraction);
        let trigger = s.rng.random_range(25.0..50.0);
        Group {
            x,
            side,
            size,
            band,
            walking,
            v,
            base_yaw,
            crossing,
            trigger,
            seed: mix64(s.street.params.seed, index as u64 + 0xbeef),
        }
    }

    /// Member `m`, placed alternately ahead of and behind the first.
    fn member(&self, s: &mut Spawn<'_>, m: usize) -> Agent {
        let dims = actors::sample_dims(ObjectClass::Pedestrian, s.rng);
        let body = Body::Pedestrian {
            cloth: actors::sample_cloth(s.rng),
            skin: 0.3,
        };
        let track = s.track(body, dims);
        let sign = if m.is_multiple_of(2) { 1.0 } else { -1.0 };
        let px = self.x + m as f64 * s.rng.random_range(0.6..1.2) * sign;
        let yc = 0.5 * (self.band.0 + self.band.1);
        let py = (yc + s.rng.random_range(-0.6..0.6)).clamp(self.band.0, self.band.1);
        let (yaw, mode) = self.heading(s, yc);
        let mut a = Agent::new(track, px, py, yaw, self.v, 0.0, mode);
        a.state.pose.phase = s.rng.random_range(0.0..TAU);
        a.v_cruise = if self.crossing { 1.3 } else { self.v };
        a.v_des = a.v_cruise;
        // Crossers wait at the curb until the ego comes (motion::cross).
        a.state.v = if self.crossing { 0.0 } else { a.v_cruise };
        a.group_seed = self.seed;
        a
    }

    /// Start heading and mode: crossers face the far sidewalk, standers any way.
    fn heading(&self, s: &mut Spawn<'_>, yc: f64) -> (f64, Mode) {
        if self.crossing {
            let yaw = if self.side > 0.0 {
                -FRAC_PI_2
            } else {
                FRAC_PI_2
            };
            let mode = Mode::Cross {
                target_y: -yc,
                then_band: (-self.band.1, -self.band.0),
                then_yaw: self.base_yaw,
                trigger: self.trigger,
            };
            (yaw, mode)
        } else {
            let yaw = if self.walking {
                self.base_yaw
            } else {
                s.rng.random_range(-3.1..3.1)
            };
            let mode = Mode::Walk {
                band: self.band,
                base_yaw: self.base_yaw,
            };
            (yaw, mode)
        }
    }
}
