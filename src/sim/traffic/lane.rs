//! Moving traffic in every lane of one travel direction.

use std::f64::consts::PI;

use rand::Rng;

use super::motion::Mode;
use super::{Agent, Spawn, Spawner, lognormal};

/// Lane traffic travelling `dir` (+1: the ego's way, −1: oncoming).
pub(super) struct LaneTraffic {
    pub dir: f64,
}

impl Spawner for LaneTraffic {
    fn spawn(&self, s: &mut Spawn<'_>) {
        for lane in 0..s.street.layout.lanes_each {
            self.lane(s, lane);
        }
    }
}

impl LaneTraffic {
    fn lane(&self, s: &mut Spawn<'_>, lane: usize) {
        let dir = self.dir;
        let (layout, knobs) = (s.street.layout, s.street.knobs);
        let highway = s.street.highway();
        let speed_median = if highway { 20.0 } else { 7.0 };
        let lane_y = layout.lane_y(dir, lane);
        let mut x = s.street.x0 + s.rng.random_range(0.0..30.0);
        while x < s.street.x1 {
            let class = s.vehicle_class();
            let (body, dims) = s.vehicle(class);
            // Urban traffic rarely crawls below 4 m/s unless it stops: slower cruisers would hold
            // up whole lanes (and the ego behind them) for minutes.
            let v =
                lognormal(s.rng, speed_median, 0.35).clamp(4.0, if highway { 30.0 } else { 16.0 });
            let yaw = if dir > 0.0 { 0.0 } else { PI };
            // Keep the ego's own start position clear.
            if !(dir > 0.0 && (lane_y - s.ego_lane).abs() < 0.5 && (-15.0..12.0).contains(&x)) {
                let track = s.track(body, dims);
                let lane_mode = Mode::Lane { lane_y };
                s.agents
                    .push(Agent::new(track, x, lane_y, yaw, v, dir, lane_mode));
                // A same-looking vehicle beside it in the next lane.
                if knobs.lookalike_pairs && layout.lanes_each > 1 && s.rng.random_bool(0.3) {
                    let other = layout.lane_y(dir, (lane + 1) % layout.lanes_each);
                    let twin = s.track(body, dims);
                    let tx = x + s.rng.random_range(-4.0..4.0);
                    let twin_mode = Mode::Lane { lane_y: other };
                    s.agents
                        .push(Agent::new(twin, tx, other, yaw, v, dir, twin_mode));
                }
            }
            x += 100.0 / knobs.vehicles_per_100m_lane * s.rng.random_range(0.4..1.6);
        }
    }
}
