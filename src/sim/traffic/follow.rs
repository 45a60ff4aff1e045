//! Car following: who drives ahead of whom, and the intelligent-driver-model acceleration.

use super::Agent;
use super::motion::Mode;
use crate::sim::actors::Body;
use crate::sim::scene::EgoState;

/// Half the width of the corridor in which another road user counts as being in one's lane.
const LANE_HALF: f64 = 1.6;
/// Ego body length for gaps measured to and from it.
pub(super) const EGO_LENGTH: f64 = 4.8;

/// One agent as the followers see it at the frame start.
struct Seen {
    x: f64,
    y: f64,
    yaw: f64,
    v: f64,
    /// Speed along +x.
    vx: f64,
    len: f64,
    dir: f64,
    /// Cyclists ride at the lane edge; vehicles overtake them rather than queue behind.
    cyclist: bool,
    /// A vehicle on the move or in a traffic mode (not parked, not a pedestrian).
    vehicle: bool,
    /// A pedestrian crossing the road: the ego stops for it.
    crossing: bool,
}

/// Everyone's frame-start state, so that every acceleration of a frame sees the same world.
pub(super) struct Snapshot {
    agents: Vec<Seen>,
    ego: EgoState,
}

impl Snapshot {
    pub fn new(agents: &[Agent], ego: EgoState) -> Snapshot {
        let agents = agents
            .iter()
            .map(|a| {
                let cyclist = matches!(a.track.body, Body::Cyclist { .. });
                Seen {
                    x: a.state.x,
                    y: a.state.y,
                    yaw: a.state.yaw,
                    v: a.state.v,
                    vx: a.state.v * a.state.yaw.cos(),
                    len: a.track.dims[0],
                    dir: a.dir,
                    cyclist,
                    vehicle: !cyclist
                        && matches!(
                            a.mode,
                            Mode::Lane { .. } | Mode::Turn { .. } | Mode::Straight
                        ),
                    crossing: matches!(a.mode, Mode::Cross { .. }) && a.state.v > 0.0,
                }
            })
            .collect();
        Snapshot { agents, ego }
    }

    /// Gap to and speed of the nearest road user ahead of one at (x, y) of length `len`
    /// travelling `dir`, leaving out agent `skip`; the ego counts when `include_ego`. Vehicles
    /// (`is_vehicle`) pass cyclists instead of following them.
    #[allow(clippy::too_many_arguments)]
    pub fn leader(
        &self,
        x: f64,
        y: f64,
        dir: f64,
        len: f64,
        skip: Option<usize>,
        include_ego: bool,
        is_vehicle: bool,
    ) -> Option<(f64, f64)> {
        let mut best: Option<(f64, f64)> = None;
        for (j, o) in self.agents.iter().enumerate() {
            if Some(j) == skip
                || o.dir != dir
                || (o.y - y).abs() > LANE_HALF
                || (is_vehicle && o.cyclist)
            {
                continue;
            }
            let gap = dir * (o.x - x) - 0.5 * (len + o.len);
            if gap > -0.5 * len && best.is_none_or(|(g, _)| gap < g) {
                best = Some((gap, o.vx * dir));
            }
        }
        let ego = &self.ego;
        // The ego counts only while it drives along the street (not once it has turned off).
        if include_ego && dir > 0.0 && ego.yaw.cos() > 0.7 && (ego.y - y).abs() < LANE_HALF {
            let gap = ego.x - x - 0.5 * (len + EGO_LENGTH);
            if gap > -0.5 * len && best.is_none_or(|(g, _)| gap < g) {
                best = Some((gap, ego.v));
            }
        }
        best
    }

    /// The vehicle ahead of the ego along its own heading (it may have turned into a cross
    /// street): gap and speed along that heading.
    pub fn ego_leader(&self, heading: f64) -> Option<(f64, f64)> {
        let e = &self.ego;
        let (s, c) = heading.sin_cos();
        let mut best: Option<(f64, f64)> = None;
        for o in self.agents.iter().filter(|o| o.vehicle || o.crossing) {
            let (dx, dy) = (o.x - e.x, o.y - e.y);
            let ahead = c * dx + s * dy;
            let lateral = -s * dx + c * dy;
            if o.crossing {
                // A pedestrian on the carriageway close to the ego's path: stop before them.
                if lateral.abs() < 2.5 && ahead > 0.0 {
                    let gap = ahead - 0.5 * EGO_LENGTH - 1.0;
                    if best.is_none_or(|(g, _)| gap < g) {
                        best = Some((gap, 0.0));
                    }
                }
                continue;
            }
            let along = (o.yaw - heading).cos();
            if lateral.abs() > LANE_HALF || along < 0.7 {
                continue;
            }
            let gap = ahead - 0.5 * (EGO_LENGTH + o.len);
            if gap > -0.5 * EGO_LENGTH && best.is_none_or(|(g, _)| gap < g) {
                best = Some((gap, o.v * along));
            }
        }
        best
    }
}

/// Every agent's acceleration for this frame: lane traffic follows its leader, turning and
/// straight-on vehicles only hold their speed, the rest move by their own rules.
pub(super) fn accelerations(agents: &[Agent], snapshot: &Snapshot) -> Vec<f64> {
    agents
        .iter()
        .enumerate()
        .map(|(i, a)| match a.mode {
            Mode::Lane { .. } => {
                let s = &a.state;
                let is_vehicle = !matches!(a.track.body, Body::Cyclist { .. });
                let lead =
                    snapshot.leader(s.x, s.y, a.dir, a.track.dims[0], Some(i), true, is_vehicle);
                idm(s.v, a.v_des, lead)
            }
            Mode::Turn { .. } | Mode::Straight => idm(a.state.v, a.v_des, None),
            _ => 0.0,
        })
        .collect()
}

/// Intelligent-driver-model acceleration towards `v_des` behind an optional leader (gap, speed).
pub(super) fn idm(v: f64, v_des: f64, leader: Option<(f64, f64)>) -> f64 {
    let (a_max, b, s0, headway): (f64, f64, f64, f64) = (1.5, 2.5, 2.0, 1.2);
    let free = if v_des > 0.1 {
        1.0 - (v / v_des).powi(4)
    } else {
        -2.0 * v.min(2.0)
    };
    let inter = match leader {
        Some((gap, v_lead)) if gap < 80.0 => {
            let s_star = s0 + v * headway + v * (v - v_lead) / (2.0 * (a_max * b).sqrt());
            (s_star.max(0.0) / gap.max(0.3)).powi(2)
        }
        _ => 0.0,
    };
    (a_max * (free - inter)).clamp(-6.0, 2.5)
}
