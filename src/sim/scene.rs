//! Procedural sequences (docs/simulator.md#scene-model): a straight street with lanes, parking,
//! lots, curbs, sidewalks, facades, poles, trees and small distractors, its cross streets (the
//! arm the ego may turn into built out), and the traffic on it (parked and moving vehicles,
//! pedestrian groups, cyclists, the ego car; spawned and driven by `super::traffic`). Everything is
//! planned for all frames up front (10 Hz), then rendered frame by frame.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::actors::{self, Body, Dims, Pose};
use super::geom::{Material, Prim, WindowGrid, mix64};
use super::traffic::{Street, Traffic};
use super::world::{Curbs, Ground, Marking, Motion, SceneObject};
use crate::kitti::ObjectClass;

pub const DT: f64 = 0.1;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RoadKind {
    City,
    Residential,
    Highway,
}

/// What a sequence is: its id, length, road type and whether the difficulty knobs
/// (docs/simulator.md#difficulty-knobs) are on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SequenceParams {
    pub id: u32,
    pub frames: usize,
    pub road: RoadKind,
    pub hard: bool,
    /// The ego turns into a cross street at one intersection (docs/simulator.md#ego-motion).
    pub turn: bool,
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
    /// Parking lots beside the street, behind the sidewalk.
    pub lots: Vec<Lot>,
    /// Where the ego leaves the street, if it does.
    pub ego_turn: Option<EgoTurn>,
}

/// A parking lot behind the sidewalk of one block side: `rows` rows of stalls at `angle` to the
/// road (π/2 perpendicular, less for angled parking), separated by aisles.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Lot {
    pub x0: f64,
    pub x1: f64,
    pub side: f64,
    pub angle: f64,
    pub rows: usize,
    /// |y| of the lot's edge nearest to the road.
    pub near: f64,
}

impl Lot {
    pub const AISLE: f64 = 6.0;
    /// Stall width along the stall's own axis.
    pub const STALL: f64 = 2.6;

    /// Depth of one row of stalls across the road axis.
    pub fn row_depth(&self) -> f64 {
        5.0 * self.angle.sin() + 2.0 * self.angle.cos().abs()
    }

    /// |y| of the lot's far edge.
    pub fn far(&self) -> f64 {
        self.near + self.rows as f64 * self.row_depth() + (self.rows as f64 - 1.0) * Lot::AISLE
    }

    /// Whether the x range [a, b] on `side` overlaps the lot (with a margin).
    pub fn overlaps(&self, side: f64, a: f64, b: f64, margin: f64) -> bool {
        side == self.side && a < self.x1 + margin && b > self.x0 - margin
    }
}

/// The ego's turn into the cross street at `x`: left (`sign` +1, towards +y) or right (−1), on
/// an arc of `radius`; the cross street's arm on that side is built out to `arm` metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EgoTurn {
    pub x: f64,
    pub sign: f64,
    pub radius: f64,
    pub arm: f64,
}

impl Layout {
    /// Lane width of the cross streets (two lanes between parked rows).
    pub fn cross_lane_width(&self) -> f64 {
        (0.5 * (self.cross_width - 4.4)).clamp(2.9, 3.5)
    }

    /// x of the lane centre on the cross street at `xi` for travel towards `dir_y` (±1 along y):
    /// right-hand traffic.
    pub fn cross_lane_x(&self, xi: f64, dir_y: f64) -> f64 {
        xi + dir_y * 0.5 * self.cross_lane_width()
    }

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

/// Knob values (docs/simulator.md#difficulty-knobs), normal vs hard.
pub(super) struct Knobs {
    pub parked_occupancy: f64,
    /// Share of block sides that have a parking lane in use.
    pub parking_block_share: f64,
    pub vehicles_per_100m_lane: f64,
    pub ped_groups_per_100m_side: f64,
    pub cyclists_per_100m: f64,
    pub turn_probability: f64,
    pub braking_rate: f64,
    pub crossing_fraction: f64,
    pub lookalike_pairs: bool,
    pub clutter: f64,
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
                parked_occupancy: parked,
                parking_block_share: park_blocks,
                vehicles_per_100m_lane: 2.0,
                ped_groups_per_100m_side: peds,
                cyclists_per_100m: 1.6,
                turn_probability: 0.45,
                braking_rate: 0.02,
                crossing_fraction: 0.2,
                lookalike_pairs: true,
                clutter: 1.5,
            }
        } else {
            Knobs {
                parked_occupancy: parked,
                parking_block_share: park_blocks,
                vehicles_per_100m_lane: 1.4,
                ped_groups_per_100m_side: peds,
                cyclists_per_100m: 1.0,
                turn_probability: 0.1,
                braking_rate: 0.01,
                crossing_fraction: 0.12,
                lookalike_pairs: false,
                clutter: 1.0,
            }
        }
    }
}

const METAL: Material = Material::solid(0.30);
const SIGN: Material = Material::retro(0.90);

/// Plans a whole sequence deterministically from its parameters.
pub fn plan(params: &SequenceParams) -> SequencePlan {
    let mut rng = ChaCha8Rng::seed_from_u64(mix64(params.seed, 0x5ce2e));
    let knobs = Knobs::new(params.road, params.hard);
    let site = Site::sample(params, &mut rng);
    let layout = site.layout;
    let ground = ground(&layout, params.road, &mut rng);
    let statics = static_world(&layout, params.road, &knobs, site.x0, site.x1, &mut rng);
    let ego_lane = layout.lane_y(
        1.0,
        if layout.lanes_each > 1 {
            rng.random_range(0..layout.lanes_each)
        } else {
            0
        },
    );
    let street = Street {
        layout: &layout,
        knobs: &knobs,
        params,
        x0: site.x0,
        x1: site.x1,
    };
    let mut traffic = Traffic::spawn(&street, ego_lane, site.ego_speed_median, &mut rng);
    let (actors, ego) = traffic.run(&street, &mut rng);
    SequencePlan {
        params: *params,
        layout,
        ground,
        statics,
        actors,
        ego,
    }
}

/// The street's cross-section, the ego's typical speed and, from it, how much street to build.
struct Site {
    layout: Layout,
    ego_speed_median: f64,
    x0: f64,
    x1: f64,
}

impl Site {
    fn sample(params: &SequenceParams, rng: &mut ChaCha8Rng) -> Site {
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
            rng.random_range(5.5..9.0)
        };
        let length_est = params.frames as f64 * DT * ego_speed_median * 1.2;
        let (x0, mut x1) = (-160.0, length_est + 220.0);
        let mut intersections = Vec::new();
        if !highway {
            let mut x = rng.random_range(30.0..120.0);
            while x < x1 {
                intersections.push(x);
                x += rng.random_range(80.0..200.0);
            }
        }
        // A turning ego needs a cross street wide enough for two lanes between parked rows.
        let turn_here = params.turn && !highway;
        let cross_width = if turn_here {
            rng.random_range(11.0..13.0)
        } else {
            rng.random_range(8.0..12.0)
        };
        let mut ego_turn = None;
        if turn_here {
            let candidates: Vec<f64> = intersections
                .iter()
                .copied()
                .filter(|x| (25.0..=(0.6 * length_est).max(40.0)).contains(x))
                .collect();
            if !candidates.is_empty() {
                let x = candidates[rng.random_range(0..candidates.len())];
                let sign = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
                let radius = if sign > 0.0 {
                    rng.random_range(10.0..15.0)
                } else {
                    rng.random_range(6.0..10.0)
                };
                ego_turn = Some(EgoTurn {
                    x,
                    sign,
                    radius,
                    arm: (length_est - x).max(60.0) + 160.0,
                });
                // Past the turn the ego never comes back: the main street ends a block later.
                x1 = x1.min(x + 170.0);
                intersections.retain(|xi| *xi < x1);
            }
        }
        let sidewalk = if highway {
            0.0
        } else {
            rng.random_range(1.5..4.0)
        };
        let half_width_walk = half_width + sidewalk;
        let lots = if highway {
            Vec::new()
        } else {
            lots(
                params,
                &intersections,
                cross_width,
                x0,
                x1,
                half_width_walk,
                rng,
            )
        };
        let layout = Layout {
            lanes_each,
            lane_width,
            parking,
            half_width,
            camber: rng.random_range(0.01..0.02),
            curb_height: rng.random_range(0.10..0.15),
            sidewalk,
            intersections,
            cross_width,
            lots,
            ego_turn,
        };
        Site {
            layout,
            ego_speed_median,
            x0,
            x1,
        }
    }
}

/// Parking lots behind the sidewalk: on some block sides a stretch of 20–45 m holds one or two
/// rows of perpendicular (60 %) or angled (45–60°) stalls (docs/simulator.md#parked-rows-and-lots).
fn lots(
    params: &SequenceParams,
    intersections: &[f64],
    cross_width: f64,
    x0: f64,
    x1: f64,
    walk: f64,
    rng: &mut ChaCha8Rng,
) -> Vec<Lot> {
    let p = match params.road {
        RoadKind::City => 0.18,
        RoadKind::Residential => 0.25,
        RoadKind::Highway => 0.0,
    } + if params.hard { 0.1 } else { 0.0 };
    let mut edges = vec![x0];
    for xi in intersections {
        edges.push(xi - 0.5 * cross_width);
        edges.push(xi + 0.5 * cross_width);
    }
    edges.push(x1);
    let mut out = Vec::new();
    for block in edges.chunks(2) {
        let (bx0, bx1) = (block[0], block[1]);
        for side in [-1.0f64, 1.0] {
            if bx1 - bx0 < 32.0 || !rng.random_bool(p) {
                continue;
            }
            let len = rng.random_range(20.0..45.0f64).min(bx1 - bx0 - 8.0);
            let slack = (bx1 - bx0 - 8.0 - len).max(0.0);
            let start = bx0 + 4.0 + rng.random::<f64>() * slack;
            let angle = if rng.random_bool(0.6) {
                std::f64::consts::FRAC_PI_2
            } else {
                rng.random_range(45.0f64..60.0).to_radians()
            };
            out.push(Lot {
                x0: start,
                x1: start + len,
                side,
                angle,
                rows: if rng.random_bool(0.5) { 2 } else { 1 },
                near: walk + 0.5,
            });
        }
    }
    out
}

/// Road surface, lane markings and curbs.
fn ground(layout: &Layout, road: RoadKind, rng: &mut ChaCha8Rng) -> Ground {
    let (lanes_each, lane_width) = (layout.lanes_each, layout.lane_width);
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
    Ground {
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
            sidewalk: Material::solid(rng.random_range(0.28..0.40)),
            verge: if road == RoadKind::City {
                Material::solid(rng.random_range(0.28..0.40))
            } else {
                Material::solid(rng.random_range(0.35..0.45))
            },
        }),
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
    let base = -layout.camber * layout.half_width;
    let top = base + layout.curb_height;
    // Blocks between intersections.
    let mut edges = vec![x0];
    for xi in &layout.intersections {
        edges.push(xi - 0.5 * layout.cross_width);
        edges.push(xi + 0.5 * layout.cross_width);
    }
    edges.push(x1);
    for block in edges.chunks(2) {
        let (bx0, bx1) = (block[0], block[1]);
        if bx1 - bx0 < 2.0 {
            continue;
        }
        for side in [-1.0f64, 1.0] {
            let strip = Strip {
                layout,
                road,
                knobs,
                side,
                x0: bx0,
                x1: bx1,
                top,
                facades_from: f64::NEG_INFINITY,
            };
            if road == RoadKind::Highway {
                guard_rail(&mut push, &strip);
            }
            facades(&mut push, &strip, rng);
            poles(&mut push, &strip, rng);
            trees(&mut push, &strip, rng);
            if layout.sidewalk > 0.0 {
                bins_and_benches(&mut push, &strip, rng);
                distractors(&mut push, &strip, rng);
            }
        }
    }
    if let Some(turn) = layout.ego_turn {
        cross_arm(&mut push, layout, road, knobs, turn, top, rng);
    }
    out
}

/// The roadside of the cross street the ego turns into, beyond the main street's own buildings:
/// built in the arm's frame (x along the arm) as a block of its own, then turned a quarter.
fn cross_arm(
    push: &mut impl FnMut(Vec<Prim>),
    layout: &Layout,
    road: RoadKind,
    knobs: &Knobs,
    turn: EgoTurn,
    top: f64,
    rng: &mut ChaCha8Rng,
) {
    let arm = Layout {
        lanes_each: 1,
        half_width: 0.5 * layout.cross_width,
        parking: 0.0,
        intersections: Vec::new(),
        lots: Vec::new(),
        ego_turn: None,
        ..layout.clone()
    };
    let walk = layout.half_width + layout.sidewalk;
    // Along the arm, |y| of the main street: street furniture starts just past its sidewalk,
    // buildings past the main street's second row of buildings.
    let (near, far) = (walk + 2.0, turn.arm);
    let (a0, a1) = if turn.sign > 0.0 {
        (near, far)
    } else {
        (-far, -near)
    };
    let mut turned = |prims: Vec<Prim>| {
        push(
            prims
                .iter()
                .map(|p| p.quarter_turned(1, [turn.x, 0.0, 0.0]))
                .collect(),
        )
    };
    for side in [-1.0f64, 1.0] {
        let strip = Strip {
            layout: &arm,
            road,
            knobs,
            side,
            x0: a0,
            x1: a1,
            top,
            facades_from: walk + 48.0,
        };
        facades(&mut turned, &strip, rng);
        poles(&mut turned, &strip, rng);
        trees(&mut turned, &strip, rng);
        if arm.sidewalk > 0.0 {
            bins_and_benches(&mut turned, &strip, rng);
            distractors(&mut turned, &strip, rng);
        }
    }
}

/// One side of one block (the street between two intersections), where its roadside stands.
struct Strip<'a> {
    layout: &'a Layout,
    road: RoadKind,
    knobs: &'a Knobs,
    side: f64,
    x0: f64,
    x1: f64,
    /// Height of the sidewalk (or verge) top.
    top: f64,
    /// Buildings only where |x| is at least this (a cross street's arm leaves room for the main
    /// street's own).
    facades_from: f64,
}

impl Strip<'_> {
    /// Whether the stretch [a, b] of this side is a parking lot.
    fn in_lot(&self, a: f64, b: f64, margin: f64) -> Option<&Lot> {
        self.layout
            .lots
            .iter()
            .find(|l| l.overlaps(self.side, a, b, margin))
    }
}

/// Guard rail on the verge.
fn guard_rail(push: &mut impl FnMut(Vec<Prim>), strip: &Strip<'_>) {
    let y = strip.side * (strip.layout.half_width + 0.8);
    let top = strip.top;
    push(vec![Prim::cuboid(
        [strip.x0, y - 0.05, top + 0.45],
        [strip.x1, y + 0.05, top + 0.75],
        METAL,
    )]);
}

/// Poles along the curb, some with a sign.
fn poles(push: &mut impl FnMut(Vec<Prim>), strip: &Strip<'_>, rng: &mut ChaCha8Rng) {
    let (hw, side, top) = (strip.layout.half_width, strip.side, strip.top);
    let mut x = strip.x0 + rng.random_range(3.0..15.0);
    while x < strip.x1 - 2.0 {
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
        x += rng.random_range(20.0..40.0) / strip.knobs.clutter;
    }
}

/// Trees beyond the sidewalk, denser in residential streets.
fn trees(push: &mut impl FnMut(Vec<Prim>), strip: &Strip<'_>, rng: &mut ChaCha8Rng) {
    let (layout, side, top) = (strip.layout, strip.side, strip.top);
    let hw = layout.half_width;
    let tree_gap = match strip.road {
        RoadKind::Residential => 10.0,
        RoadKind::City => 25.0,
        RoadKind::Highway => 18.0,
    } / strip.knobs.clutter;
    let mut x = strip.x0 + rng.random_range(2.0..tree_gap);
    while x < strip.x1 - 2.0 {
        let y = side * (hw + layout.sidewalk + rng.random_range(0.8..2.5));
        let trunk_h = rng.random_range(2.0..3.0);
        let crown = rng.random_range(1.5..4.0);
        if strip.in_lot(x - crown, x + crown, 0.0).is_some() {
            x += tree_gap * rng.random_range(0.6..1.6);
            continue;
        }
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
}

/// Bins and benches at the back of the sidewalk.
fn bins_and_benches(push: &mut impl FnMut(Vec<Prim>), strip: &Strip<'_>, rng: &mut ChaCha8Rng) {
    let (layout, side, top) = (strip.layout, strip.side, strip.top);
    let hw = layout.half_width;
    let mut x = strip.x0 + rng.random_range(5.0..30.0);
    while x < strip.x1 - 2.0 {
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
        x += rng.random_range(15.0..45.0) / strip.knobs.clutter;
    }
}

/// A (min, max) range to sample from.
type Span = (f64, f64);

fn facades(push: &mut impl FnMut(Vec<Prim>), strip: &Strip<'_>, rng: &mut ChaCha8Rng) {
    let (layout, road, side, top) = (strip.layout, strip.road, strip.side, strip.top);
    let (bx0, bx1) = (strip.x0, strip.x1);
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
        let mut sb = rng.random_range(setback.0..setback.1);
        let h = rng.random_range(height.0..height.1);
        let wall = facade_wall(road, rng);
        let window_grid = WindowGrid {
            glass: Material::glass(rng.random_range(0.03..0.08), 0.6),
            floor_height: rng.random_range(2.8..3.4),
            window_height: rng.random_range(1.2..1.6),
            column_period: rng.random_range(2.5..4.0),
            window_width: rng.random_range(1.0..1.6),
            run_axis: 0,
            storefront: road == RoadKind::City && rng.random_bool(0.4),
        };
        let hedge = rng.random_bool(p_hedge);
        let hedge_h = rng.random_range(0.8..2.0);
        let skip = x.abs().min((x + len).abs()) < strip.facades_from;
        // Behind a parking lot the building stands back beyond the lot.
        let lot = strip.in_lot(x, x + len, 2.0);
        if let Some(l) = lot {
            sb = sb.max(l.far() - walk + 2.0);
        }
        if !skip {
            let y_front = side * (walk + sb);
            let y_rear = side * (walk + sb + 12.0);
            let mut prim = Prim::cuboid(
                [x, y_front.min(y_rear), top - 0.1],
                [x + len, y_front.max(y_rear), top + h],
                wall,
            );
            prim.windows = Some(window_grid);
            push(vec![prim]);
            if hedge && lot.is_none() {
                let y = side * (walk + 0.5 * sb);
                push(vec![Prim::cuboid(
                    [x, y - 0.4, top],
                    [x + len, y + 0.4, top + hedge_h],
                    Material::porous(rng.random_range(0.3..0.45), 0.8),
                )]);
            }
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
        let mut depth = walk + rng.random_range(22.0..35.0);
        if let Some(l) = strip.in_lot(x, x + len, 2.0) {
            depth = depth.max(l.far() + 16.0);
        }
        let depth = side * depth;
        let h = rng.random_range(8.0..22.0);
        let (mat, porous) = if rng.random_bool(0.4) {
            (Material::porous(rng.random_range(0.3..0.45), 0.8), true)
        } else {
            (facade_wall(road, rng), false)
        };
        let thickness = if porous { 6.0 } else { 10.0 };
        let skip = x.abs().min((x + len).abs()) < strip.facades_from;
        if !skip {
            push(vec![Prim::cuboid(
                [x, depth.min(depth + side * thickness), top - 0.1],
                [x + len, depth.max(depth + side * thickness), top + h],
                mat,
            )]);
        }
        x += len + rng.random_range(0.0..3.0);
    }
}

/// A facade's wall material on the KITTI scale: plaster or render, brick, concrete, dark
/// cladding (docs/simulator.md#materials).
fn facade_wall(road: RoadKind, rng: &mut ChaCha8Rng) -> Material {
    let u: f64 = rng.random();
    let (lo, hi) = match road {
        RoadKind::City if u < 0.15 => (0.12, 0.2),
        _ if u < 0.45 => (0.3, 0.42),
        _ if u < 0.75 => (0.2, 0.3),
        _ => (0.3, 0.38),
    };
    Material::solid(rng.random_range(lo..hi))
}

/// Small roadside things of pedestrian and cyclist size (docs/simulator.md#static-world):
/// parked bicycles in racks, bollards at the corners, parking meters and planters on city
/// sidewalks. None of them is labelled; they are what a tracker must not lock on to.
fn distractors(push: &mut impl FnMut(Vec<Prim>), strip: &Strip<'_>, rng: &mut ChaCha8Rng) {
    let (layout, side, top) = (strip.layout, strip.side, strip.top);
    let (hw, walk) = (layout.half_width, layout.half_width + layout.sidewalk);
    let clutter = strip.knobs.clutter;
    // Bicycle racks: 2–6 bicycles across the sidewalk, 0.75 m apart, at the curb or at the
    // building line; a few lean along a wall.
    let mut x = strip.x0 + rng.random_range(5.0..40.0);
    while x < strip.x1 - 4.0 {
        let n = rng.random_range(2..=6);
        let at_curb = rng.random_bool(0.6);
        let along = rng.random_bool(0.15);
        for k in 0..n {
            let frame = rng.random_range(0.15..0.45f32);
            let len = rng.random_range(1.65..1.8);
            let bike = super::actors::parked_bicycle(len, frame);
            let (turns, cx, cy) = if along {
                let y = side * (walk - 0.35);
                (
                    if side > 0.0 { 0 } else { 2 },
                    x + k as f64 * (len + 0.3),
                    y,
                )
            } else {
                let y = if at_curb {
                    side * (hw + 0.3 + 0.5 * len)
                } else {
                    side * (walk - 0.2 - 0.5 * len)
                };
                (if side > 0.0 { 1 } else { 3 }, x + k as f64 * 0.75, y)
            };
            push(
                bike.iter()
                    .map(|p| p.quarter_turned(turns, [cx, cy, top]))
                    .collect(),
            );
        }
        x += rng.random_range(25.0..70.0) / clutter;
    }
    // Bollards at both ends of the block (the corners of the intersections).
    for end in [strip.x0 + 1.0, strip.x1 - 1.0] {
        if !rng.random_bool(0.5) {
            continue;
        }
        let n = rng.random_range(3..=6);
        let dir = if end < 0.5 * (strip.x0 + strip.x1) {
            1.0
        } else {
            -1.0
        };
        let h = rng.random_range(0.8..1.1);
        let r = rng.random_range(0.07..0.12);
        let rho = rng.random_range(0.25..0.5f32);
        for k in 0..n {
            let bx = end + dir * k as f64 * 1.5;
            push(vec![Prim::cylinder(
                [bx, side * (hw + 0.4), top + 0.5 * h],
                [0.0, 0.0, 1.0],
                0.5 * h,
                r,
                Material::solid(rho),
            )]);
        }
    }
    if strip.road != RoadKind::City {
        return;
    }
    // Parking meters and planters along the curb.
    let mut x = strip.x0 + rng.random_range(3.0..20.0);
    while x < strip.x1 - 2.0 {
        let y = side * (hw + 0.45);
        if rng.random_bool(0.7) {
            push(vec![Prim::cuboid(
                [x - 0.12, y - 0.1, top],
                [x + 0.12, y + 0.1, top + 1.35],
                Material::solid(rng.random_range(0.2..0.4)),
            )]);
        } else {
            let r = rng.random_range(0.4..0.6);
            let h = rng.random_range(0.5..0.9);
            push(vec![Prim::cylinder(
                [x, side * (hw + 0.3 + r), top + 0.5 * h],
                [0.0, 0.0, 1.0],
                0.5 * h,
                r,
                Material::solid(rng.random_range(0.25..0.4)),
            )]);
        }
        x += rng.random_range(15.0..35.0) / clutter;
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
