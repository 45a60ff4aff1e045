//! Every non-highway sequence shows each target class early, in front of the ego: a cyclist, a
//! pedestrian group, a parked van and a car ahead in the ego's lane; and cyclists riding the
//! ego's way along the route, whom the ego overtakes slowly, for the long cyclist tracks that
//! the test split needs.

use rand::Rng;

use super::motion::Mode;
use super::{Agent, Spawn, Spawner};
use crate::kitti::ObjectClass;

pub(super) struct Showcase;

impl Spawner for Showcase {
    fn spawn(&self, s: &mut Spawn<'_>) {
        if s.street.highway() {
            return;
        }
        s.cyclist_spots.push((s.rng.random_range(10.0..22.0), 1.0));
        let mut x = s.rng.random_range(60.0..160.0);
        while x < s.street.x1 - 100.0 {
            s.cyclist_spots.push((x, 1.0));
            x += s.rng.random_range(80.0..200.0);
        }
        s.ped_spots.push((s.rng.random_range(8.0..22.0), -1.0));
        parked_van(s);
        lead_car(s);
    }
}

/// A van parked on the right, in place of any parked vehicle there.
fn parked_van(s: &mut Spawn<'_>) {
    let layout = s.street.layout;
    let (body, dims) = s.vehicle(ObjectClass::Van);
    let y = if layout.parking > 0.0 {
        layout.parking_y(-1.0)
    } else {
        -(layout.half_width - 1.0)
    };
    let x = s.rng.random_range(16.0..30.0);
    s.agents.retain(|a| {
        !(a.mode == Mode::Parked
            && a.state.y < 0.0
            && (a.state.x - x).abs() < 0.5 * (a.track.dims[0] + dims[0]) + 0.5)
    });
    let track = s.track(body, dims);
    s.agents
        .push(Agent::new(track, x, y, 0.0, 0.0, 0.0, Mode::Parked));
}

fn lead_car(s: &mut Spawn<'_>) {
    let (body, dims) = s.vehicle(ObjectClass::Car);
    let track = s.track(body, dims);
    let x = s.rng.random_range(14.0..24.0);
    // A little faster than the ego, so that it draws away (or turns off) instead of leading
    // the whole sequence.
    let (lane_y, v) = (
        s.ego_lane,
        s.ego_speed_median * s.rng.random_range(1.1..1.4),
    );
    let mode = Mode::Lane { lane_y };
    s.agents
        .push(Agent::new(track, x, lane_y, 0.0, v, 1.0, mode));
}
