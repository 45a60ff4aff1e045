//! Procedural sequences (spec §5): a straight street with lanes, parking, curbs, sidewalks,
//! facades, poles and trees; parked and moving vehicles, pedestrian groups and cyclists; the ego
//! car. Everything is planned for all frames up front (10 Hz), then rendered frame by frame.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::actors::{self, Body, Dims, Pose};
use super::geom::{Material, Prim, WindowGrid, mix64};
use super::sensor::sample_std_normal;
use super::world::{Curbs, Ground, Marking, Motion, SceneObject};
use crate::kitti::ObjectClass;

pub const DT: f64 = 0.1;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RoadKind {
    City,
    Residential,
    Highway,
}

/// What a sequence is: its id, length, road type and whether the §5.4 difficulty knobs are on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SequenceParams {
    pub id: u32,
    pub frames: usize,
    pub road: RoadKind,
    pub hard: bool,
    pub seed: u64,
}

/// Street cross-section and intersections.
#[derive(Debug, Clone)]
pub struct Layout {
    pub lanes_each: usize,
    pub lane_width: f64,
    pub parking: f64,
    pub half_width: f64,
    pub camber: f64,
    pub curb_height: f64,
    pub sidewalk: f64,
    pub intersections: Vec<f64>,
    pub cross_width: f64,
}

impl Layout {
    pub fn in_intersection(&self, x: f64, margin: f64) -> bool {
        self.intersections
            .iter()
            .any(|xi| (x - xi).abs() < 0.5 * self.cross_width + margin)
    }

    /// Height of whatever an actor stands on at (x, y): road, or sidewalk top beyond the curb.
    pub fn surface_height(&self, x: f64, y: f64) -> f64 {
        let road = -self.camber * y.abs().min(self.half_width);
        if y.abs() > self.half_width && !self.in_intersection(x, 0.0) {
            road + self.curb_height
        } else {
            road
        }
    }

    /// Centre of traffic lane `i` (0 = innermost) for travel direction `dir` (+1 along +x on the
    /// right, y < 0; −1 on the left).
    pub fn lane_y(&self, dir: f64, i: usize) -> f64 {
        -dir * (i as f64 + 0.5) * self.lane_width
    }

    pub fn parking_y(&self, side: f64) -> f64 {
        side * (self.lanes_each as f64 * self.lane_width + 0.5 * self.parking)
    }
}

/// One actor's per-frame state in the road frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ActorState {
    pub x: f64,
    pub y: f64,
    pub yaw: f64,
    pub v: f64,
    pub omega: f64,
    pub pose: Pose,
}

#[derive(Debug, Clone)]
pub struct ActorTrack {
    pub body: Body,
    pub dims: Dims,
    pub states: Vec<ActorState>,
    /// Beyond this camera range the actor becomes a DontCare region, not a label.
    pub label_range: f64,
}

impl ActorTrack {
    pub fn class(&self) -> ObjectClass {
        self.body.class()
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EgoState {
    pub x: f64,
    pub y: f64,
    pub yaw: f64,
    pub v: f64,
    pub omega: f64,
    pub pitch: f64,
    pub roll: f64,
    pub bounce: f64,
}

pub struct SequencePlan {
    pub params: SequenceParams,
    pub layout: Layout,
    pub ground: Ground,
    pub statics: Vec<SceneObject>,
    pub actors: Vec<ActorTrack>,
    pub ego: Vec<EgoState>,
}

/// Knob values of §5.4, normal vs hard.
struct Knobs {
    parked_occupancy: f64,
    /// Share of block sides that have a parking lane in use.
    parking_block_share: f64,
    vehicles_per_100m_lane: f64,
    ped_groups_per_100m_side: f64,
    cyclists_per_100m: f64,
    turn_probability: f64,
    braking_rate: f64,
    crossing_fraction: f64,
    lookalike_pairs: bool,
    clutter: f64,
}

impl Knobs {
    fn new(road: RoadKind, hard: bool) -> Knobs {
        let (peds, parked, park_blocks) = match road {
            RoadKind::City => (3.2, 0.7, 0.65),
            RoadKind::Residential => (2.0, 0.65, 0.7),
            RoadKind::Highway => (0.0, 0.0, 0.0),
        };
        if hard {
            Knobs {
                parked_occupancy: (parked + 0.2f64).min(0.95),
                parking_block_share: (park_blocks + 0.25f64).min(1.0),
                vehicles_per_100m_lane: 2.0,
                ped_groups_per_100m_side: peds * 1.4,
                cyclists_per_100m: 1.6,
                turn_probability: 0.45,
                braking_rate: 0.05,
                crossing_fraction: 0.25,
                lookalike_pairs: true,
                clutter: 1.5,
            }
        } else {
            Knobs {
                parked_occupancy: parked,
                parking_block_share: park_blocks,
                vehicles_per_100m_lane: 0.9,
                ped_groups_per_100m_side: peds,
                cyclists_per_100m: 1.0,
                turn_probability: 0.1,
                braking_rate: 0.01,
                crossing_fraction: 0.06,
                lookalike_pairs: false,
                clutter: 1.0,
            }
        }
    }
}

const CONCRETE: Material = Material::solid(0.34);
const GRASS: Material = Material::solid(0.40);
const METAL: Material = Material::solid(0.30);
const SIGN: Material = Material::retro(0.90);

/// Plans a whole sequence deterministically from its parameters.
pub fn plan(params: &SequenceParams) -> SequencePlan {
    let mut rng = ChaCha8Rng::seed_from_u64(mix64(params.seed, 0x5ce2e));
    let knobs = Knobs::new(params.road, params.hard);
    let highway = params.road == RoadKind::Highway;
    let lanes_each = match params.road {
        RoadKind::Highway => rng.random_range(2..=3),
        RoadKind::City => rng.random_range(1..=2),
        RoadKind::Residential => 1,
    };
    let lane_width = rng.random_range(3.25..3.5);
    let parking = if highway {
        0.0
    } else {
        rng.random_range(2.0..2.5)
    };
    let half_width = lanes_each as f64 * lane_width + parking + if highway { 1.0 } else { 0.0 };
    let ego_speed_median = if highway {
        rng.random_range(15.0..22.0)
    } else {
        rng.random_range(4.0..7.0)
    };
    let length_est = params.frames as f64 * DT * ego_speed_median * 1.2;
    let (x0, x1) = (-160.0, length_est + 220.0);
    let mut intersections = Vec::new();
    if !highway {
        let mut x = rng.random_range(30.0..120.0);
        while x < x1 {
            intersections.push(x);
            x += rng.random_range(80.0..200.0);
        }
    }
    let layout = Layout {
        lanes_each,
        lane_width,
        parking,
        half_width,
        camber: rng.random_range(0.01..0.02),
        curb_height: rng.random_range(0.10..0.15),
        sidewalk: if highway {
            0.0
        } else {
            rng.random_range(1.5..4.0)
        },
        intersections,
        cross_width: rng.random_range(8.0..12.0),
    };
    let mut markings = vec![Marking {
        y: 0.0,
        width: 0.12,
        dashed: lanes_each == 1,
    }];
    for i in 1..=lanes_each {
        for s in [-1.0, 1.0] {
            markings.push(Marking {
                y: s * i as f64 * lane_width,
                width: 0.12,
                dashed: i < lanes_each,
            });
        }
    }
    let ground = Ground {
        camber: layout.camber,
        half_width: layout.half_width,
        roughness: 0.02,
        markings,
        asphalt: Material::solid(rng.random_range(0.29..0.35)),
        paint: Material::solid(rng.random_range(0.5..0.7)),
        curbs: Some(Curbs {
            height: layout.curb_height,
            sidewalk_width: layout.sidewalk,
            gaps: layout
                .intersections
                .iter()
                .map(|x| (x - 0.5 * layout.cross_width, x + 0.5 * layout.cross_width))
                .collect(),
            sidewalk: CONCRETE,
            verge: if params.road == RoadKind::City {
                CONCRETE
            } else {
                GRASS
            },
        }),
    };
    let statics = static_world(&layout, params.road, &knobs, x0, x1, &mut rng);
    let ego_lane = layout.lane_y(
        1.0,
        if lanes_each > 1 {
            rng.random_range(0..lanes_each)
        } else {
            0
        },
    );
    let mut traffic = Traffic::spawn(
        &layout,
        params,
        &knobs,
        ego_lane,
        ego_speed_median,
        x0,
        x1,
        &mut rng,
    );
    let (actors, ego) = traffic.run(&layout, params, &knobs, &mut rng);
    SequencePlan {
        params: *params,
        layout,
        ground,
        statics,
        actors,
        ego,
    }
}

fn static_world(
    layout: &Layout,
    road: RoadKind,
    knobs: &Knobs,
    x0: f64,
    x1: f64,
    rng: &mut ChaCha8Rng,
) -> Vec<SceneObject> {
    let mut out = Vec::new();
    let mut push =
        |prims: Vec<Prim>| out.push(SceneObject::new(Motion::fixed([0.0; 3], 0.0), prims, None));
    let hw = layout.half_width;
    let base = -layout.camber * hw;
    let top = base + layout.curb_height;
    // Blocks between intersections.
    let mut edges = vec![x0];
    for xi in &layout.intersections {
        edges.push(xi - 0.5 * layout.cross_width);
        edges.push(xi + 0.5 * layout.cross_width);
    }
    edges.push(x1);
    let highway = road == RoadKind::Highway;
    for block in edges.chunks(2) {
        let (bx0, bx1) = (block[0], block[1]);
        if bx1 - bx0 < 2.0 {
            continue;
        }
        for side in [-1.0f64, 1.0] {
            if highway {
                // Guard rail on the verge.
                let y = side * (hw + 0.8);
                push(vec![Prim::cuboid(
                    [bx0, y - 0.05, top + 0.45],
                    [bx1, y + 0.05, top + 0.75],
                    METAL,
                )]);
            }
            facades(&mut push, layout, road, side, bx0, bx1, top, rng);
            // Poles, signs, trees, bins and benches along the block.
            let mut x = bx0 + rng.random_range(3.0..15.0);
            while x < bx1 - 2.0 {
                let y = side * (hw + 0.5);
                let hgt = rng.random_range(3.0..9.0);
                let r = rng.random_range(0.05..0.15);
                let mut prims = vec![Prim::cylinder(
                    [x, y, top + 0.5 * hgt],
                    [0.0, 0.0, 1.0],
                    0.5 * hgt,
                    r,
                    METAL,
                )];
                if rng.random_bool(0.3) {
                    prims.push(Prim::cuboid(
                        [x - 0.03, y - 0.3, top + hgt - 0.7],
                        [x + 0.03, y + 0.3, top + hgt - 0.1],
                        SIGN,
                    ));
                }
                push(prims);
                x += rng.random_range(20.0..40.0) / knobs.clutter;
            }
            let tree_gap = match road {
                RoadKind::Residential => 10.0,
                RoadKind::City => 25.0,
                RoadKind::Highway => 18.0,
            } / knobs.clutter;
            let mut x = bx0 + rng.random_range(2.0..tree_gap);
            while x < bx1 - 2.0 {
                let y = side * (hw + layout.sidewalk + rng.random_range(0.8..2.5));
                let trunk_h = rng.random_range(2.0..3.0);
                let crown = rng.random_range(1.5..4.0);
                push(vec![
                    Prim::cylinder(
                        [x, y, top + 0.5 * trunk_h],
                        [0.0, 0.0, 1.0],
                        0.5 * trunk_h,
                        rng.random_range(0.1..0.3),
                        Material::solid(0.35),
                    ),
                    Prim::ellipsoid(
                        [x, y, top + trunk_h + 0.7 * crown],
                        [crown, crown, 0.8 * crown],
                        Material::porous(rng.random_range(0.3..0.45), rng.random_range(0.3..0.7)),
                    ),
                ]);
                x += tree_gap * rng.random_range(0.6..1.6);
            }
            if layout.sidewalk > 0.0 {
                let mut x = bx0 + rng.random_range(5.0..30.0);
                while x < bx1 - 2.0 {
                    let y = side * (hw + layout.sidewalk - 0.5);
                    let (l, w, h) = if rng.random_bool(0.5) {
                        (0.6, 0.6, 1.05)
                    } else {
                        (1.8, 0.6, 0.85)
                    };
                    push(vec![Prim::cuboid(
                        [x - 0.5 * l, y - 0.5 * w, top],
                        [x + 0.5 * l, y + 0.5 * w, top + h],
                        Material::solid(rng.random_range(0.15..0.4)),
                    )]);
                    x += rng.random_range(15.0..45.0) / knobs.clutter;
                }
            }
        }
    }
    out
}

/// A (min, max) range to sample from.
type Span = (f64, f64);

#[allow(clippy::too_many_arguments)]
fn facades(
    push: &mut impl FnMut(Vec<Prim>),
    layout: &Layout,
    road: RoadKind,
    side: f64,
    bx0: f64,
    bx1: f64,
    top: f64,
    rng: &mut ChaCha8Rng,
) {
    let (setback, length, gap, height, p_hedge): (Span, Span, Span, Span, f64) = match road {
        RoadKind::City => ((2.0, 5.0), (15.0, 40.0), (0.0, 4.0), (10.0, 25.0), 0.05),
        RoadKind::Residential => ((5.0, 10.0), (8.0, 16.0), (4.0, 14.0), (6.0, 11.0), 0.5),
        RoadKind::Highway => ((15.0, 30.0), (10.0, 30.0), (30.0, 120.0), (4.0, 9.0), 0.0),
    };
    let walk = layout.half_width + layout.sidewalk;
    let mut x = bx0 + rng.random_range(0.0..4.0);
    while x < bx1 - 4.0 {
        let len: f64 = rng.random_range(length.0..length.1);
        let len = len.min(bx1 - x);
        let sb = rng.random_range(setback.0..setback.1);
        let h = rng.random_range(height.0..height.1);
        let y_front = side * (walk + sb);
        let y_rear = side * (walk + sb + 12.0);
        let wall = Material::solid(rng.random_range(0.2..0.4));
        let mut prim = Prim::cuboid(
            [x, y_front.min(y_rear), top - 0.1],
            [x + len, y_front.max(y_rear), top + h],
            wall,
        );
        prim.windows = Some(WindowGrid {
            glass: Material::glass(0.05, 0.6),
            floor_height: rng.random_range(2.8..3.4),
            window_height: rng.random_range(1.2..1.6),
            column_period: rng.random_range(2.5..4.0),
            window_width: rng.random_range(1.0..1.6),
        });
        push(vec![prim]);
        if rng.random_bool(p_hedge) {
            let y = side * (walk + 0.5 * sb);
            let hh = rng.random_range(0.8..2.0);
            push(vec![Prim::cuboid(
                [x, y - 0.4, top],
                [x + len, y + 0.4, top + hh],
                Material::porous(0.38, 0.8),
            )]);
        }
        x += len + rng.random_range(gap.0..gap.1);
    }
    // A second, taller row farther back (buildings, tree lines) closes the skyline between
    // the street facades, as in KITTI's town scenes where the top lasers rarely see sky.
    if road == RoadKind::Highway {
        return;
    }
    let mut x = bx0;
    while x < bx1 - 4.0 {
        let len: f64 = rng.random_range(15.0..45.0);
        let len = len.min(bx1 - x);
        let depth = side * (walk + rng.random_range(22.0..35.0));
        let h = rng.random_range(8.0..22.0);
        let (mat, porous) = if rng.random_bool(0.4) {
            (Material::porous(0.38, 0.8), true)
        } else {
            (Material::solid(rng.random_range(0.2..0.4)), false)
        };
        let thickness = if porous { 6.0 } else { 10.0 };
        push(vec![Prim::cuboid(
            [x, depth.min(depth + side * thickness), top - 0.1],
            [x + len, depth.max(depth + side * thickness), top + h],
            mat,
        )]);
        x += len + rng.random_range(0.0..3.0);
    }
}

/// Longitudinal controller state of a vehicle-like agent.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Mode {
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
    Walk {
        band: (f64, f64),
        base_yaw: f64,
    },
    Cross {
        target_y: f64,
        then_band: (f64, f64),
        then_yaw: f64,
    },
}

#[derive(Debug, Clone)]
struct Agent {
    track: ActorTrack,
    state: ActorState,
    dir: f64,
    mode: Mode,
    v_des: f64,
    v_cruise: f64,
    stop_timer: f64,
    /// Shared by the members of a pedestrian group so they keep walking together.
    group_seed: u64,
    turn_done: bool,
}

struct Traffic {
    agents: Vec<Agent>,
    ego: EgoState,
    ego_lane: f64,
    ego_speed_median: f64,
    ego_v_des: f64,
    ego_timer: f64,
    seq_pitch: f64,
}

fn wrap(a: f64) -> f64 {
    crate::geometry::wrap_angle(a)
}

fn lognormal(rng: &mut ChaCha8Rng, median: f64, sigma: f64) -> f64 {
    median * (sigma * sample_std_normal(rng)).exp()
}

impl Traffic {
    #[allow(clippy::too_many_arguments)]
    fn spawn(
        layout: &Layout,
        params: &SequenceParams,
        knobs: &Knobs,
        ego_lane: f64,
        ego_speed_median: f64,
        x0: f64,
        x1: f64,
        rng: &mut ChaCha8Rng,
    ) -> Traffic {
        let mut agents: Vec<Agent> = Vec::new();
        let highway = params.road == RoadKind::Highway;
        let new_track = |body: Body, dims: Dims, rng: &mut ChaCha8Rng| ActorTrack {
            body,
            dims,
            states: Vec::with_capacity(params.frames),
            // Annotators labelled far pedestrians and cyclists less often than far cars: these
            // ranges reproduce §3.3's range medians and the tracklet lengths of §3.4.
            label_range: match body.class() {
                ObjectClass::Pedestrian => rng.random_range(18.0..40.0),
                ObjectClass::Cyclist => rng.random_range(25.0..50.0),
                _ => rng.random_range(25.0..70.0),
            },
        };
        let vehicle_body = |rng: &mut ChaCha8Rng, class: ObjectClass, dims: Dims| match class {
            ObjectClass::Van => Body::Van {
                paint: rng.random_range(0.25..0.45),
            },
            ObjectClass::Truck => Body::Truck {
                paint: actors::sample_paint(rng),
            },
            _ => actors::sample_car_body(rng, dims[2]),
        };
        let pick_class = |rng: &mut ChaCha8Rng| {
            let u: f64 = rng.random();
            if u < 0.84 {
                ObjectClass::Car
            } else if u < 0.97 {
                ObjectClass::Van
            } else {
                ObjectClass::Truck
            }
        };
        let agent =
            |track: ActorTrack, x: f64, y: f64, yaw: f64, v: f64, dir: f64, mode: Mode| Agent {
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
            };
        // Parked rows, on a share of the block sides.
        let mut park_blocks: Vec<Vec<bool>> = Vec::new();
        for _ in 0..2 {
            park_blocks.push(
                (0..=layout.intersections.len())
                    .map(|_| layout.parking > 0.0 && rng.random_bool(knobs.parking_block_share))
                    .collect(),
            );
        }
        let block_of = |x: f64| layout.intersections.iter().filter(|xi| **xi < x).count();
        let side_index = |side: f64| usize::from(side > 0.0);
        if layout.parking > 0.0 {
            for side in [-1.0f64, 1.0] {
                let blocks = &park_blocks[side_index(side)];
                let mut x = x0;
                while x < x1 {
                    if layout.in_intersection(x, 6.0) || !blocks[block_of(x)] {
                        x += 3.0;
                        continue;
                    }
                    if !rng.random_bool(knobs.parked_occupancy) {
                        x += rng.random_range(4.0..7.0);
                        continue;
                    }
                    let class = pick_class(rng);
                    let dims = actors::sample_dims(class, rng);
                    let body = vehicle_body(rng, class, dims);
                    let facing = if side < 0.0 || rng.random_bool(0.5) {
                        0.0
                    } else {
                        std::f64::consts::PI
                    };
                    let yaw = facing + rng.random_range(-3f64..3.0).to_radians();
                    let y = layout.parking_y(side) + rng.random_range(-0.2..0.2);
                    let track = new_track(body, dims, rng);
                    agents.push(agent(
                        track,
                        x + 0.5 * dims[0],
                        y,
                        yaw,
                        0.0,
                        0.0,
                        Mode::Parked,
                    ));
                    x += dims[0] + rng.random_range(0.5..2.5);
                }
            }
        }
        // Moving traffic in every lane, both directions.
        let speed_median = if highway { 20.0 } else { 7.0 };
        for dir in [1.0f64, -1.0] {
            for lane in 0..layout.lanes_each {
                let lane_y = layout.lane_y(dir, lane);
                let mut x = x0 + rng.random_range(0.0..30.0);
                while x < x1 {
                    let class = pick_class(rng);
                    let dims = actors::sample_dims(class, rng);
                    let body = vehicle_body(rng, class, dims);
                    let v = lognormal(rng, speed_median, 0.35)
                        .clamp(2.0, if highway { 30.0 } else { 16.0 });
                    let yaw = if dir > 0.0 { 0.0 } else { std::f64::consts::PI };
                    // Keep the ego's own start position clear.
                    if !(dir > 0.0 && (lane_y - ego_lane).abs() < 0.5 && (-15.0..12.0).contains(&x))
                    {
                        let track = new_track(body, dims, rng);
                        agents.push(agent(track, x, lane_y, yaw, v, dir, Mode::Lane { lane_y }));
                        if knobs.lookalike_pairs && layout.lanes_each > 1 && rng.random_bool(0.3) {
                            let other = layout.lane_y(dir, (lane + 1) % layout.lanes_each);
                            let twin = new_track(body, dims, rng);
                            agents.push(agent(
                                twin,
                                x + rng.random_range(-4.0..4.0),
                                other,
                                yaw,
                                v,
                                dir,
                                Mode::Lane { lane_y: other },
                            ));
                        }
                    }
                    x += 100.0 / knobs.vehicles_per_100m_lane * rng.random_range(0.4..1.6);
                }
            }
        }
        // Cyclists near the right edge of the traffic lanes.
        let edge = layout.lanes_each as f64 * layout.lane_width - 0.6;
        let n_cyc = ((x1 - x0) / 100.0 * knobs.cyclists_per_100m).round() as usize;
        let mut cyclists = Vec::new();
        for _ in 0..n_cyc {
            let dir = if rng.random_bool(0.6) { 1.0 } else { -1.0 };
            cyclists.push((rng.random_range(x0..x1), dir));
        }
        let mut peds = Vec::new();
        if layout.sidewalk > 0.0 {
            let n_groups =
                ((x1 - x0) / 100.0 * knobs.ped_groups_per_100m_side * 2.0).round() as usize;
            while peds.len() < n_groups {
                let x = rng.random_range(x0..x1);
                let side = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
                // Fewer groups walk behind a parked row, where they would be hidden anyway.
                if park_blocks[side_index(side)][block_of(x)] && !rng.random_bool(0.35) {
                    continue;
                }
                peds.push((x, side));
            }
        }
        // Every non-highway sequence shows each target class early, in front of the ego.
        if !highway {
            cyclists.push((rng.random_range(10.0..22.0), 1.0));
            // Cyclists riding the ego's way along the route: the ego overtakes them slowly,
            // so they give the long cyclist tracks that the test split needs.
            let mut x = rng.random_range(60.0..160.0);
            while x < x1 - 100.0 {
                cyclists.push((x, 1.0));
                x += rng.random_range(80.0..200.0);
            }
            peds.push((rng.random_range(8.0..22.0), -1.0));
            let dims = actors::sample_dims(ObjectClass::Van, rng);
            let body = vehicle_body(rng, ObjectClass::Van, dims);
            let y = if layout.parking > 0.0 {
                layout.parking_y(-1.0)
            } else {
                -(layout.half_width - 1.0)
            };
            let x = rng.random_range(16.0..30.0);
            agents.retain(|a| {
                !(a.mode == Mode::Parked
                    && a.state.y < 0.0
                    && (a.state.x - x).abs() < 0.5 * (a.track.dims[0] + dims[0]) + 0.5)
            });
            let track = new_track(body, dims, rng);
            agents.push(agent(track, x, y, 0.0, 0.0, 0.0, Mode::Parked));
            let dims = actors::sample_dims(ObjectClass::Car, rng);
            let body = vehicle_body(rng, ObjectClass::Car, dims);
            let track = new_track(body, dims, rng);
            agents.push(agent(
                track,
                rng.random_range(14.0..24.0),
                ego_lane,
                0.0,
                ego_speed_median,
                1.0,
                Mode::Lane { lane_y: ego_lane },
            ));
        }
        for (x, dir) in cyclists {
            let dims = actors::sample_dims(ObjectClass::Cyclist, rng);
            let body = Body::Cyclist {
                cloth: rng.random_range(0.15..0.4),
                frame: rng.random_range(0.2..0.4),
            };
            let y = -dir * edge;
            let stopped = rng.random_bool(0.12);
            let v = if stopped {
                0.0
            } else {
                lognormal(rng, 3.4, 0.3).clamp(2.0, 7.0)
            };
            let yaw = if dir > 0.0 { 0.0 } else { std::f64::consts::PI };
            let track = new_track(body, dims, rng);
            let mut a = agent(track, x, y, yaw, v, dir, Mode::Lane { lane_y: y });
            a.v_cruise = if stopped { 0.0 } else { v };
            agents.push(a);
        }
        for (gi, (x, side)) in peds.into_iter().enumerate() {
            let size = match rng.random_range(0..10) {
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
            let walking = rng.random_bool(0.45);
            let v = if walking {
                rng.random_range(1.0..1.6)
            } else {
                0.0
            };
            let base_yaw = if rng.random_bool(0.5) {
                0.0
            } else {
                std::f64::consts::PI
            };
            let crossing =
                !layout.intersections.is_empty() && rng.random_bool(knobs.crossing_fraction);
            let group_seed = mix64(params.seed, gi as u64 + 0xbeef);
            let yc = 0.5 * (band.0 + band.1);
            for m in 0..size {
                let dims = actors::sample_dims(ObjectClass::Pedestrian, rng);
                let body = Body::Pedestrian {
                    cloth: rng.random_range(0.15..0.4),
                    skin: 0.3,
                };
                let track = new_track(body, dims, rng);
                let px =
                    x + m as f64 * rng.random_range(0.6..1.2) * if m % 2 == 0 { 1.0 } else { -1.0 };
                let py = (yc + rng.random_range(-0.6..0.6)).clamp(band.0, band.1);
                let (yaw, mode) = if crossing {
                    let target_y = -yc;
                    let other_band = (-band.1, -band.0);
                    (
                        if side > 0.0 {
                            -std::f64::consts::FRAC_PI_2
                        } else {
                            std::f64::consts::FRAC_PI_2
                        },
                        Mode::Cross {
                            target_y,
                            then_band: other_band,
                            then_yaw: base_yaw,
                        },
                    )
                } else {
                    (
                        if walking {
                            base_yaw
                        } else {
                            rng.random_range(-3.1..3.1)
                        },
                        Mode::Walk { band, base_yaw },
                    )
                };
                let mut a = agent(track, px, py, yaw, v, 0.0, mode);
                a.state.pose.phase = rng.random_range(0.0..std::f64::consts::TAU);
                a.v_cruise = if crossing { 1.3 } else { v };
                a.v_des = a.v_cruise;
                a.state.v = a.v_cruise;
                a.group_seed = group_seed;
                agents.push(a);
            }
        }
        let seq_pitch = (-0.4 + 0.5 * sample_std_normal(rng))
            .clamp(-1.4, 0.8)
            .to_radians();
        Traffic {
            agents,
            ego: EgoState {
                x: 0.0,
                y: ego_lane,
                yaw: 0.0,
                v: ego_speed_median,
                omega: 0.0,
                pitch: seq_pitch,
                roll: 0.0,
                bounce: 0.0,
            },
            ego_lane,
            ego_speed_median,
            ego_v_des: ego_speed_median,
            ego_timer: rng.random_range(5.0..15.0),
            seq_pitch,
        }
    }

    /// Steps everyone at 10 Hz for the sequence's frames and returns the recorded tracks.
    fn run(
        &mut self,
        layout: &Layout,
        params: &SequenceParams,
        knobs: &Knobs,
        rng: &mut ChaCha8Rng,
    ) -> (Vec<ActorTrack>, Vec<EgoState>) {
        let mut ego_track = Vec::with_capacity(params.frames);
        let highway = params.road == RoadKind::Highway;
        for f in 0..params.frames {
            let t = f as f64 * DT;
            // Record the frame-start state with the rates used during this sweep.
            self.ego.pitch = self.seq_pitch
                + 0.15f64.to_radians() * (1.3 * t).sin() * rng.random_range(0.5..1.0);
            self.ego.roll =
                layout.camber.atan() * self.ego.y.signum() + 0.1f64.to_radians() * (0.9 * t).sin();
            self.ego.bounce =
                0.01 * (std::f64::consts::TAU * 1.5 * t).sin() * (self.ego.v / 5.0).min(1.0);
            let ego_now = self.ego;
            // Decide accelerations from the current snapshot.
            let snapshot: Vec<(f64, f64, f64, f64, f64)> = self
                .agents
                .iter()
                .map(|a| {
                    (
                        a.state.x,
                        a.state.y,
                        a.state.v * a.state.yaw.cos(),
                        a.track.dims[0],
                        a.dir,
                    )
                })
                .collect();
            let leader_gap = |x: f64,
                              y: f64,
                              dir: f64,
                              len: f64,
                              skip: Option<usize>,
                              include_ego: bool|
             -> Option<(f64, f64)> {
                let mut best: Option<(f64, f64)> = None;
                for (j, &(xo, yo, vx, lo, dir_o)) in snapshot.iter().enumerate() {
                    if Some(j) == skip || dir_o != dir || (yo - y).abs() > 1.6 {
                        continue;
                    }
                    let gap = dir * (xo - x) - 0.5 * (len + lo);
                    if gap > -0.5 * len && best.is_none_or(|(g, _)| gap < g) {
                        best = Some((gap, vx * dir));
                    }
                }
                if include_ego && dir > 0.0 && (ego_now.y - y).abs() < 1.6 {
                    let gap = ego_now.x - x - 0.5 * (len + 4.8);
                    if gap > -0.5 * len && best.is_none_or(|(g, _)| gap < g) {
                        best = Some((gap, ego_now.v));
                    }
                }
                best
            };
            let mut accel = vec![0.0; self.agents.len()];
            for (i, a) in self.agents.iter().enumerate() {
                if let Mode::Lane { .. } = a.mode {
                    let lead =
                        leader_gap(a.state.x, a.state.y, a.dir, a.track.dims[0], Some(i), true);
                    accel[i] = idm(a.state.v, a.v_des, lead);
                } else if let Mode::Turn { .. } | Mode::Straight = a.mode {
                    accel[i] = idm(a.state.v, a.v_des, None);
                }
            }
            let ego_lead = leader_gap(self.ego.x, self.ego.y, 1.0, 4.8, None, false);
            let ego_acc = idm(self.ego.v, self.ego_v_des, ego_lead).clamp(-3.5, 2.0);

            for (i, a) in self.agents.iter_mut().enumerate() {
                a.track.states.push(a.state);
                step_agent(a, accel[i], layout, knobs, highway, t, rng);
            }
            // Pedestrian groups share decisions: copy the first member's heading offset and speed.
            ego_track.push(ego_now);
            self.step_ego(ego_acc, layout, rng);
        }
        let tracks = self.agents.drain(..).map(|a| a.track).collect();
        (tracks, ego_track)
    }

    fn step_ego(&mut self, acc: f64, layout: &Layout, rng: &mut ChaCha8Rng) {
        self.ego_timer -= DT;
        if self.ego_timer <= 0.0 {
            if rng.random_bool(0.08) {
                self.ego_v_des = 0.0;
                self.ego_timer = rng.random_range(2.0..6.0);
            } else {
                self.ego_v_des = lognormal(rng, self.ego_speed_median, 0.45)
                    .clamp(1.0, self.ego_speed_median * 2.5);
                self.ego_timer = rng.random_range(5.0..15.0);
                if layout.lanes_each > 1 && rng.random_bool(0.3) {
                    self.ego_lane = layout.lane_y(1.0, rng.random_range(0..layout.lanes_each));
                }
            }
        }
        let e = &mut self.ego;
        e.v = (e.v + acc * DT).max(0.0);
        let yaw_des = (0.25 * (self.ego_lane - e.y)).clamp(-0.12, 0.12);
        let max_rate = if e.v > 0.5 { (3.0 / e.v).min(0.5) } else { 0.0 };
        e.omega = ((yaw_des - e.yaw) / 0.6).clamp(-max_rate, max_rate);
        e.yaw += e.omega * DT;
        e.x += e.v * e.yaw.cos() * DT;
        e.y += e.v * e.yaw.sin() * DT;
    }
}

/// Intelligent-driver-model acceleration towards `v_des` behind an optional leader (gap, speed).
fn idm(v: f64, v_des: f64, leader: Option<(f64, f64)>) -> f64 {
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

fn step_agent(
    a: &mut Agent,
    acc: f64,
    layout: &Layout,
    knobs: &Knobs,
    highway: bool,
    t: f64,
    rng: &mut ChaCha8Rng,
) {
    let s = &mut a.state;
    match a.mode {
        Mode::Parked => {
            s.v = 0.0;
            s.omega = 0.0;
        }
        Mode::Lane { lane_y } => {
            // Stop-and-go and sudden braking events.
            a.stop_timer -= DT;
            if a.stop_timer <= 0.0 {
                if a.v_des > 0.0 && !highway && rng.random_bool((knobs.braking_rate * DT).min(1.0))
                {
                    a.v_des = 0.0;
                    a.stop_timer = rng.random_range(2.0..8.0);
                } else {
                    a.v_des = a.v_cruise;
                }
            }
            let is_cyclist = matches!(a.track.body, Body::Cyclist { .. });
            // Turning into a cross street at the next intersection.
            let at_intersection = layout
                .intersections
                .iter()
                .any(|xi| (a.dir * (*xi - s.x) - 3.0).abs() < 0.5 * s.v * DT + 0.05);
            if !a.turn_done && !is_cyclist && s.v > 1.0 && at_intersection {
                a.turn_done = true;
                if rng.random_bool(knobs.turn_probability) {
                    let sign = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
                    a.mode = Mode::Turn {
                        target_yaw: wrap(s.yaw + sign * std::f64::consts::FRAC_PI_2),
                        radius: rng.random_range(8.0..15.0),
                        sign,
                    };
                    a.v_des = a.v_cruise.min(6.0);
                }
            }
            let base = if a.dir > 0.0 {
                0.0
            } else {
                std::f64::consts::PI
            };
            let yaw_des = base + a.dir * (0.25 * (lane_y - s.y)).clamp(-0.15, 0.15);
            let max_rate = if s.v > 0.3 {
                (3.0 / s.v).min(0.52)
            } else {
                0.0
            };
            s.omega = (wrap(yaw_des - s.yaw) / 0.6).clamp(-max_rate, max_rate);
        }
        Mode::Turn {
            target_yaw,
            radius,
            sign,
        } => {
            let rate = (s.v / radius).min(0.6);
            if wrap(target_yaw - s.yaw).abs() <= rate * DT + 1e-3 {
                s.yaw = target_yaw;
                s.omega = 0.0;
                a.mode = Mode::Straight;
            } else {
                s.omega = sign * rate;
            }
        }
        Mode::Straight => {
            s.omega = 0.0;
        }
        Mode::Walk { band, base_yaw } => {
            // Markov stop/go with 2–8 s dwell, shared per group through the group seed.
            let key = mix64(a.group_seed, (t / 4.0) as u64);
            let moving = a.v_cruise > 0.0 && !key.is_multiple_of(5);
            let standing = !moving;
            a.v_des = if moving { a.v_cruise } else { 0.0 };
            s.v += (a.v_des - s.v).clamp(-1.5 * DT, 1.0 * DT);
            if standing {
                // Turning on the spot now and then.
                let turn = mix64(a.group_seed ^ 0x77, (t / 3.0) as u64);
                s.omega = if turn.is_multiple_of(7) { 0.6 } else { 0.0 };
            } else {
                let yc = 0.5 * (band.0 + band.1);
                let heading_noise = 0.25 * sample_std_normal(rng);
                let toward =
                    wrap(base_yaw - s.yaw) * 0.8 + (yc - s.y) * 0.3 * base_yaw.cos().signum();
                s.omega = (toward + heading_noise).clamp(-1.0, 1.0);
            }
        }
        Mode::Cross {
            target_y,
            then_band,
            then_yaw,
        } => {
            s.v = 1.3;
            s.omega = 0.0;
            if (s.y - target_y).abs() < 0.3 {
                a.mode = Mode::Walk {
                    band: then_band,
                    base_yaw: then_yaw,
                };
                s.yaw = then_yaw;
            }
        }
    }
    if matches!(
        a.mode,
        Mode::Lane { .. } | Mode::Turn { .. } | Mode::Straight
    ) {
        s.v = (s.v + acc * DT).max(0.0);
    }
    s.yaw = wrap(s.yaw + s.omega * DT);
    s.x += s.v * s.yaw.cos() * DT;
    s.y += s.v * s.yaw.sin() * DT;
    match a.track.body {
        Body::Pedestrian { .. } => {
            s.pose.phase =
                (s.pose.phase + std::f64::consts::TAU * s.v / 1.4 * DT) % std::f64::consts::TAU;
            s.pose.swing = (s.v / 1.2).min(1.0);
        }
        Body::Cyclist { .. } => {
            s.pose.phase =
                (s.pose.phase + std::f64::consts::TAU * s.v / 5.0 * DT) % std::f64::consts::TAU;
            s.pose.swing = 1.0;
        }
        _ => {}
    }
}

impl SequencePlan {
    pub fn frames(&self) -> usize {
        self.ego.len()
    }

    /// Objects of one actor at a frame, in the road frame, moving during the sweep.
    pub fn actor_object(&self, index: usize, frame: usize, slot: Option<u32>) -> SceneObject {
        let track = &self.actors[index];
        let s = track.states[frame];
        let z = self.layout.surface_height(s.x, s.y);
        let motion = Motion {
            p0: [s.x, s.y, z],
            yaw0: s.yaw,
            v: [s.v * s.yaw.cos(), s.v * s.yaw.sin(), 0.0],
            omega: s.omega,
        };
        SceneObject::new(motion, actors::build(&track.body, track.dims, s.pose), slot)
    }
}
