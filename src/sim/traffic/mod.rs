//! What moves on the street: one spawner per actor kind, the agents they create, and the 10 Hz
//! loop that drives the agents and the ego car together.
//!
//! A kind is a [`Spawner`] in its own file, listed in [`KINDS`]. Kinds draw from the sequence's
//! one RNG in list order, so the list's order is part of the output, and a new kind that draws
//! changes every draw after its own (the data set with them).

mod cross;
mod cyclist;
mod ego;
mod follow;
mod lane;
mod motion;
mod parked;
mod pedestrian;
mod showcase;

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::actors::{self, Body, Dims, Pose};
use super::scene::{ActorState, ActorTrack, DT, EgoState, Knobs, Layout, RoadKind, SequenceParams};
use super::sensor::sample_std_normal;
use crate::kitti::ObjectClass;
use ego::Ego;
use follow::Snapshot;
use motion::Mode;

/// Every actor kind, in spawn order.
const KINDS: &[&dyn Spawner] = &[
    &parked::ParkedRows,
    &lane::LaneTraffic { dir: 1.0 },
    &lane::LaneTraffic { dir: -1.0 },
    &cyclist::Cyclists,
    &pedestrian::PedestrianGroups,
    &showcase::Showcase,
    &cross::CrossStreet,
];

/// One kind of actor.
///
/// Cyclists and pedestrians only note spots in `spawn` and build their agents in `finish`, after
/// every kind has spawned: the showcase adds its early riders and walkers to those spots, so that
/// they look and move like the others.
trait Spawner {
    /// Adds this kind's agents to `s.agents`, or notes spots for `finish`.
    fn spawn(&self, s: &mut Spawn<'_>);
    /// Builds agents at the spots that the `spawn` passes noted.
    fn finish(&self, _s: &mut Spawn<'_>) {}
}

/// The street that traffic is spawned on and driven along.
pub(super) struct Street<'a> {
    pub layout: &'a Layout,
    pub knobs: &'a Knobs,
    pub params: &'a SequenceParams,
    /// The planned stretch of road, [x0, x1).
    pub x0: f64,
    pub x1: f64,
}

impl Street<'_> {
    fn highway(&self) -> bool {
        self.params.road == RoadKind::Highway
    }

    /// Index of the block (stretch between intersections) that contains `x`.
    fn block_of(&self, x: f64) -> usize {
        self.layout
            .intersections
            .iter()
            .filter(|xi| **xi < x)
            .count()
    }
}

/// Spawning state shared by the kinds.
struct Spawn<'a> {
    street: &'a Street<'a>,
    ego_lane: f64,
    ego_speed_median: f64,
    rng: &'a mut ChaCha8Rng,
    agents: Vec<Agent>,
    /// Per side (0: right, y < 0) and block: whether the block's parking lane is in use.
    park_blocks: [Vec<bool>; 2],
    /// Cyclist spots (x, travel direction).
    cyclist_spots: Vec<(f64, f64)>,
    /// Pedestrian group spots (x, side).
    ped_spots: Vec<(f64, f64)>,
}

fn side_index(side: f64) -> usize {
    usize::from(side > 0.0)
}

impl Spawn<'_> {
    fn parked_block(&self, side: f64, x: f64) -> bool {
        self.park_blocks[side_index(side)]
            .get(self.street.block_of(x))
            .copied()
            .unwrap_or(false)
    }

    fn track(&mut self, body: Body, dims: Dims) -> ActorTrack {
        ActorTrack {
            body,
            dims,
            states: Vec::with_capacity(self.street.params.frames),
            // Annotators labelled far pedestrians and cyclists less often than far cars: these
            // ranges reproduce KITTI's range medians and tracklet lengths
            // (docs/simulator.md#kitti-label-statistics).
            // Vans and trucks stand out above the parked cars and were labelled farther out
            // (KITTI's Van tracks start at a median 55 m, its Car tracks at 40 m).
            label_range: match body.class() {
                ObjectClass::Pedestrian => self.rng.random_range(18.0..40.0),
                ObjectClass::Cyclist => self.rng.random_range(25.0..50.0),
                ObjectClass::Van | ObjectClass::Truck => self.rng.random_range(40.0..85.0),
                _ => self.rng.random_range(25.0..70.0),
            },
        }
    }

    fn vehicle_class(&mut self) -> ObjectClass {
        let u: f64 = self.rng.random();
        if u < 0.84 {
            ObjectClass::Car
        } else if u < 0.97 {
            ObjectClass::Van
        } else {
            ObjectClass::Truck
        }
    }

    /// Body and label size of a vehicle of `class`.
    fn vehicle(&mut self, class: ObjectClass) -> (Body, Dims) {
        let dims = actors::sample_dims(class, self.rng);
        let body = match class {
            ObjectClass::Van => Body::Van {
                paint: self.rng.random_range(0.25..0.45),
            },
            ObjectClass::Truck => Body::Truck {
                paint: actors::sample_paint(self.rng),
            },
            _ => actors::sample_car_body(self.rng, dims[2]),
        };
        (body, dims)
    }
}

#[derive(Debug, Clone)]
struct Agent {
    track: ActorTrack,
    state: ActorState,
    /// Travel direction along x for lane users (±1); 0 for parked vehicles and pedestrians.
    dir: f64,
    mode: Mode,
    /// The speed the controller aims for now (0 while stopping).
    v_des: f64,
    /// The speed it returns to after a stop.
    v_cruise: f64,
    /// Seconds until the next stop-or-go decision of lane traffic.
    stop_timer: f64,
    /// Shared by the members of a pedestrian group so they keep walking together.
    group_seed: u64,
    /// A vehicle decides once, at its first intersection, whether to turn.
    turn_done: bool,
    /// A decided turn: where its arc starts (x), its sign and radius.
    pending_turn: Option<(f64, f64, f64)>,
}

impl Agent {
    fn new(track: ActorTrack, x: f64, y: f64, yaw: f64, v: f64, dir: f64, mode: Mode) -> Agent {
        Agent {
            track,
            state: ActorState {
                x,
                y,
                yaw,
                v,
                omega: 0.0,
                pose: Pose {
                    phase: 0.0,
                    swing: 0.0,
                },
            },
            dir,
            mode,
            v_des: v,
            v_cruise: v,
            stop_timer: 0.0,
            group_seed: 0,
            turn_done: false,
            pending_turn: None,
        }
    }
}

fn lognormal(rng: &mut ChaCha8Rng, median: f64, sigma: f64) -> f64 {
    median * (sigma * sample_std_normal(rng)).exp()
}

pub(super) struct Traffic {
    agents: Vec<Agent>,
    ego: Ego,
}

impl Traffic {
    /// Spawns every kind along the street, the ego at x = 0 in `ego_lane`.
    pub(super) fn spawn(
        street: &Street<'_>,
        ego_lane: f64,
        ego_speed_median: f64,
        rng: &mut ChaCha8Rng,
    ) -> Traffic {
        let blocks = street.layout.intersections.len() + 1;
        let mut s = Spawn {
            street,
            ego_lane,
            ego_speed_median,
            rng,
            agents: Vec::new(),
            park_blocks: [vec![false; blocks], vec![false; blocks]],
            cyclist_spots: Vec::new(),
            ped_spots: Vec::new(),
        };
        for kind in KINDS {
            kind.spawn(&mut s);
        }
        for kind in KINDS {
            kind.finish(&mut s);
        }
        let ego = Ego::new(ego_lane, ego_speed_median, street.layout, s.rng);
        Traffic {
            agents: s.agents,
            ego,
        }
    }

    /// Steps everyone at 10 Hz for the sequence's frames and returns the recorded tracks.
    pub(super) fn run(
        &mut self,
        street: &Street<'_>,
        rng: &mut ChaCha8Rng,
    ) -> (Vec<ActorTrack>, Vec<EgoState>) {
        let frames = street.params.frames;
        let mut ego_track = Vec::with_capacity(frames);
        for f in 0..frames {
            let t = f as f64 * DT;
            // Record the frame-start state with the rates used during this sweep.
            self.ego.sway(street.layout, t, rng);
            let ego_now = self.ego.state;
            // Decide accelerations from the current snapshot.
            let snapshot = Snapshot::new(&self.agents, ego_now);
            let accel = follow::accelerations(&self.agents, &snapshot);
            let ego_acc = self.ego.acceleration(&snapshot);
            for (a, acc) in self.agents.iter_mut().zip(accel) {
                a.track.states.push(a.state);
                motion::step(a, acc, street, t, ego_now.x, rng);
            }
            ego_track.push(ego_now);
            self.ego.step(ego_acc, street.layout, rng);
        }
        let tracks = self.agents.drain(..).map(|a| a.track).collect();
        (tracks, ego_track)
    }
}
