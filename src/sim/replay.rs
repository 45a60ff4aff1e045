//! The `kitti-layout` preset (docs/simulator.md#kitti-layout): KITTI's own SOT test split
//! (scenes 19–20) replayed through this simulator's sensor model. The object layout comes from
//! the real `label_02` files the user points at (classes, sizes, per-frame poses, occlusion and
//! truncation, DontCare regions, track ids); the points are ray-cast by the HDL-64E model against
//! bodies at exactly those label poses, in a procedural world built around the ego path that the
//! labels imply. The label files are written back unchanged, so the SOT tracklets and their frame
//! counts are KITTI's own; nothing of KITTI is stored in the project.
//!
//! The approximations:
//! - **Ego motion** comes from the labels alone: between consecutive frames, a RANSAC over the
//!   co-visible tracks (each one a rigid-motion hypothesis from its position and heading; vehicles
//!   count more than pedestrians; the previous motion breaks ties) finds the motion that most
//!   objects agree is static, refined by least squares over the agreeing ones. Frames with no
//!   co-visible object keep the previous motion.
//! - **Ground**: one plane under the sensor per frame, its height and pitch fitted to the bottoms
//!   of the labelled boxes (smoothed over ±1.5 s; 1.73 m and level where the boxes are too few).
//!   No curbs or sidewalks.
//! - **Unlabelled objects**: static tracks (parked vehicles, standing people) stay where they
//!   were before and after their labelled frames, so the world behind and beside the ego keeps
//!   them; moving objects exist only while labelled. Nothing stands in DontCare regions.
//! - **Roadside**: buildings, trees and poles along both sides of the ego path, set back beyond
//!   every object that ever stood or moved there.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use super::actors::{self, Body, Pose};
use super::geom::{Material, Prim, WindowGrid, mix64};
use super::scan::{firing_poses, scan};
use super::sensor::{Randomisation, SensorUnit};
use super::world::{FrameScene, Ground, Motion, SceneObject, SensorPose};
use super::{SimOptions, SimReport};
use crate::error::{Error, Result};
use crate::geometry::{Box3, wrap_angle};
use crate::kitti::{Calib, LabelRow, ObjectClass, layout, read_label_file, write_velodyne};

const DT: f64 = 0.1;
/// Objects and roadside farther than this from the sensor cannot return a point.
const RENDER_RADIUS: f64 = 110.0;

/// Where the user's KITTI labels live: a folder with `label_02/` (and ideally `calib/`). Accepts
/// the KITTI root (`DIR/training/label_02`), its `training` folder, or `label_02` itself.
pub fn resolve_labels_root(dir: &Path) -> Result<PathBuf> {
    let candidates = [
        dir.join("training"),
        dir.to_path_buf(),
        dir.parent().map(Path::to_path_buf).unwrap_or_default(),
    ];
    candidates
        .into_iter()
        .find(|c| c.join("label_02").is_dir())
        .ok_or_else(|| {
            Error::invalid_file(
                dir,
                "no label_02/ folder here, under training/, or as this folder (the KITTI \
                 tracking labels are needed for --preset kitti-layout)",
            )
        })
}

/// One labelled object of one frame, in the velodyne frame.
#[derive(Debug, Clone)]
struct Obj {
    track: i64,
    class: ObjectClass,
    bbox: Box3,
}

/// A 2D rigid pose in the world: position and heading.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Pose2 {
    x: f64,
    y: f64,
    yaw: f64,
}

impl Pose2 {
    fn apply(&self, p: [f64; 2]) -> [f64; 2] {
        let (s, c) = self.yaw.sin_cos();
        [self.x + c * p[0] - s * p[1], self.y + s * p[0] + c * p[1]]
    }
}

/// A rigid motion of the sensor frame between two frames: p₁ = R(θ)·p₀ + t.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Step {
    theta: f64,
    t: [f64; 2],
}

impl Step {
    const ZERO: Step = Step {
        theta: 0.0,
        t: [0.0, 0.0],
    };

    fn apply(&self, p: [f64; 2]) -> [f64; 2] {
        let (s, c) = self.theta.sin_cos();
        [
            c * p[0] - s * p[1] + self.t[0],
            s * p[0] + c * p[1] + self.t[1],
        ]
    }

    /// Sensor pose after this step: E₁ = E₀ ∘ T⁻¹.
    fn advance(&self, e: Pose2) -> Pose2 {
        let (s, c) = self.theta.sin_cos();
        // T⁻¹(0) = Rᵀ·(−t).
        let q = [
            -(c * self.t[0] + s * self.t[1]),
            s * self.t[0] - c * self.t[1],
        ];
        let p = e.apply(q);
        Pose2 {
            x: p[0],
            y: p[1],
            yaw: wrap_angle(e.yaw - self.theta),
        }
    }
}

fn class_weight(c: ObjectClass) -> f64 {
    match c {
        ObjectClass::Car | ObjectClass::Van | ObjectClass::Truck | ObjectClass::Tram => 1.0,
        ObjectClass::Misc => 0.8,
        _ => 0.4,
    }
}

/// The sensor's motion from frame k to k+1, from the tracks both frames label.
fn estimate_step(a: &[Obj], b: &[Obj], prior: Step) -> Step {
    let by_track: BTreeMap<i64, &Obj> = b.iter().map(|o| (o.track, o)).collect();
    let pairs: Vec<(&Obj, &Obj)> = a
        .iter()
        .filter_map(|o| by_track.get(&o.track).map(|p| (o, *p)))
        .collect();
    if pairs.is_empty() {
        return prior;
    }
    let tol = |p: [f64; 2]| 0.15 + 0.004 * p[0].hypot(p[1]);
    let inliers = |s: &Step| -> Vec<usize> {
        pairs
            .iter()
            .enumerate()
            .filter(|(_, (o, p))| {
                let q = s.apply([o.bbox.x, o.bbox.y]);
                (q[0] - p.bbox.x).hypot(q[1] - p.bbox.y) < tol([o.bbox.x, o.bbox.y])
            })
            .map(|(i, _)| i)
            .collect()
    };
    let score = |s: &Step, idx: &[usize]| -> f64 {
        let near_prior = (s.theta - prior.theta).abs() < 0.02
            && (s.t[0] - prior.t[0]).hypot(s.t[1] - prior.t[1]) < 0.3;
        idx.iter()
            .map(|i| class_weight(pairs[*i].0.class))
            .sum::<f64>()
            + if near_prior { 0.5 } else { 0.0 }
    };
    let mut hypotheses = vec![prior];
    for (o, p) in &pairs {
        let theta = wrap_angle(p.bbox.yaw - o.bbox.yaw);
        // Headings flip by π for near-square boxes; the position alone then decides.
        for th in [theta, 0.0, prior.theta] {
            let (s, c) = th.sin_cos();
            let t = [
                p.bbox.x - (c * o.bbox.x - s * o.bbox.y),
                p.bbox.y - (s * o.bbox.x + c * o.bbox.y),
            ];
            if th.abs() < 0.2 {
                hypotheses.push(Step { theta: th, t });
            }
        }
    }
    let mut best = (f64::NEG_INFINITY, prior, Vec::new());
    for h in hypotheses {
        let idx = inliers(&h);
        let mut sc = score(&h, &idx);
        // A motion far from the previous one (more than 0.3 m or 2° per frame, i.e. an
        // acceleration beyond 30 m/s²) needs at least two vehicles' worth of agreement.
        let jump = (h.theta - prior.theta).abs() > 0.035
            || (h.t[0] - prior.t[0]).hypot(h.t[1] - prior.t[1]) > 0.3;
        if jump && sc < 2.0 {
            sc -= 10.0;
        }
        if sc > best.0 {
            best = (sc, h, idx);
        }
    }
    let (_, hyp, idx) = best;
    if idx.is_empty() {
        return prior;
    }
    if idx.len() < 2 {
        return hyp;
    }
    // Weighted 2D Procrustes over the agreeing tracks.
    let (mut w_sum, mut ca, mut cb) = (0.0, [0.0; 2], [0.0; 2]);
    for &i in &idx {
        let (o, p) = pairs[i];
        let w = class_weight(o.class);
        w_sum += w;
        ca = [ca[0] + w * o.bbox.x, ca[1] + w * o.bbox.y];
        cb = [cb[0] + w * p.bbox.x, cb[1] + w * p.bbox.y];
    }
    ca = [ca[0] / w_sum, ca[1] / w_sum];
    cb = [cb[0] / w_sum, cb[1] / w_sum];
    let (mut sxx, mut sxy) = (0.0, 0.0);
    for &i in &idx {
        let (o, p) = pairs[i];
        let w = class_weight(o.class);
        let (ax, ay) = (o.bbox.x - ca[0], o.bbox.y - ca[1]);
        let (bx, by) = (p.bbox.x - cb[0], p.bbox.y - cb[1]);
        sxx += w * (ax * bx + ay * by);
        sxy += w * (ax * by - ay * bx);
    }
    let theta = sxy.atan2(sxx);
    if (theta - hyp.theta).abs() > 0.05 {
        return hyp;
    }
    let (s, c) = theta.sin_cos();
    Step {
        theta,
        t: [
            cb[0] - (c * ca[0] - s * ca[1]),
            cb[1] - (s * ca[0] + c * ca[1]),
        ],
    }
}

/// Sensor height and pitch per frame from the labelled boxes' bottoms (z = a + b·x in the
/// velodyne frame), smoothed; level at 1.73 m where too few boxes say otherwise.
fn ground_fit(frames: &[Vec<Obj>], default_height: f64) -> Vec<(f64, f64)> {
    let raw: Vec<Option<(f64, f64)>> = frames
        .iter()
        .map(|objs| {
            let pts: Vec<(f64, f64)> = objs
                .iter()
                .filter(|o| {
                    let r = o.bbox.x.hypot(o.bbox.y);
                    (3.0..40.0).contains(&r) && o.bbox.x > 0.0
                })
                .map(|o| (o.bbox.x, o.bbox.z - 0.5 * o.bbox.h))
                .collect();
            if pts.len() < 2 {
                return None;
            }
            let n = pts.len() as f64;
            let mx = pts.iter().map(|p| p.0).sum::<f64>() / n;
            let mz = pts.iter().map(|p| p.1).sum::<f64>() / n;
            let sxx: f64 = pts.iter().map(|p| (p.0 - mx).powi(2)).sum();
            let b = if pts.len() >= 3 && sxx > 100.0 {
                pts.iter().map(|p| (p.0 - mx) * (p.1 - mz)).sum::<f64>() / sxx
            } else {
                0.0
            };
            let b = b.clamp(-0.035, 0.035);
            let a = mz - b * mx;
            Some((-a, b.atan()))
        })
        .collect();
    // ±15 frames, median of what is there.
    (0..frames.len())
        .map(|k| {
            let lo = k.saturating_sub(15);
            let hi = (k + 16).min(frames.len());
            let mut h: Vec<f64> = raw[lo..hi].iter().flatten().map(|v| v.0).collect();
            let mut p: Vec<f64> = raw[lo..hi].iter().flatten().map(|v| v.1).collect();
            if h.is_empty() {
                return (default_height, 0.0);
            }
            h.sort_by(f64::total_cmp);
            p.sort_by(f64::total_cmp);
            (h[h.len() / 2].clamp(1.5, 1.95), p[p.len() / 2])
        })
        .collect()
}

/// One track's appearance and whereabouts in the world.
struct TrackInfo {
    body: Body,
    dims: [f64; 3],
    /// World pose (x, y, yaw) and bottom height per labelled frame.
    world: BTreeMap<usize, (Pose2, f64)>,
    /// Where a static track stays outside its labelled frames.
    rest: Option<(Pose2, f64)>,
}

fn body_for(class: ObjectClass, dims: [f64; 3], rng: &mut ChaCha8Rng) -> Body {
    match class {
        ObjectClass::Car => actors::sample_car_body(rng, dims[2]),
        ObjectClass::Van => Body::Van {
            paint: rng.random_range(0.25..0.45),
        },
        ObjectClass::Truck | ObjectClass::Tram => Body::Truck {
            paint: actors::sample_paint(rng),
        },
        ObjectClass::Pedestrian | ObjectClass::PersonSitting => Body::Pedestrian {
            cloth: actors::sample_cloth(rng),
            skin: 0.3,
        },
        ObjectClass::Cyclist => Body::Cyclist {
            cloth: actors::sample_cloth(rng),
            frame: rng.random_range(0.2..0.4),
        },
        _ => Body::Misc {
            rho: rng.random_range(0.15..0.4),
        },
    }
}

/// The whole replayed scene: sensor poses, tracks, roadside.
struct Replay {
    frames: usize,
    sensor: Vec<(Pose2, f64, f64)>,
    tracks: BTreeMap<i64, TrackInfo>,
    statics: Vec<SceneObject>,
    ground: Ground,
}

impl Replay {
    fn build(rows: &[LabelRow], calib: &Calib, seed: u64, default_height: f64) -> Replay {
        let frames = rows.iter().map(|r| r.frame as usize + 1).max().unwrap_or(0);
        let mut per_frame: Vec<Vec<Obj>> = vec![Vec::new(); frames];
        for r in rows.iter().filter(|r| r.class != ObjectClass::DontCare) {
            per_frame[r.frame as usize].push(Obj {
                track: r.track_id,
                class: r.class,
                bbox: calib.label_to_box(r, true),
            });
        }
        // Ego path.
        let mut ego = Vec::with_capacity(frames);
        let mut e = Pose2 {
            x: 0.0,
            y: 0.0,
            yaw: 0.0,
        };
        let mut prior = Step::ZERO;
        for k in 0..frames {
            ego.push(e);
            if k + 1 < frames {
                prior = estimate_step(&per_frame[k], &per_frame[k + 1], prior);
                e = prior.advance(e);
            }
        }
        let ground = ground_fit(&per_frame, default_height);
        let sensor: Vec<(Pose2, f64, f64)> = ego
            .iter()
            .zip(&ground)
            .map(|(e, (h, p))| (*e, *h, *p))
            .collect();
        // Tracks in the world.
        let mut tracks: BTreeMap<i64, TrackInfo> = BTreeMap::new();
        for (k, objs) in per_frame.iter().enumerate() {
            let (pose, height, pitch) = sensor[k];
            for o in objs {
                let t = tracks.entry(o.track).or_insert_with(|| {
                    let mut rng = ChaCha8Rng::seed_from_u64(mix64(seed, 0x7ac0 + o.track as u64));
                    let dims = [o.bbox.l, o.bbox.w, o.bbox.h];
                    TrackInfo {
                        body: body_for(o.class, dims, &mut rng),
                        dims,
                        world: BTreeMap::new(),
                        rest: None,
                    }
                });
                let p = pose.apply([o.bbox.x, o.bbox.y]);
                // Bottom height in the world (ground at 0 under the sensor).
                let bottom = height + o.bbox.z - 0.5 * o.bbox.h - pitch * o.bbox.x;
                t.world.insert(
                    k,
                    (
                        Pose2 {
                            x: p[0],
                            y: p[1],
                            yaw: wrap_angle(pose.yaw + o.bbox.yaw),
                        },
                        bottom,
                    ),
                );
            }
        }
        for t in tracks.values_mut() {
            let ps: Vec<&(Pose2, f64)> = t.world.values().collect();
            let mut steps: Vec<f64> = t
                .world
                .iter()
                .zip(t.world.iter().skip(1))
                .filter(|((a, _), (b, _))| *b - *a == 1)
                .map(|((_, a), (_, b))| (a.0.x - b.0.x).hypot(a.0.y - b.0.y) / DT)
                .collect();
            steps.sort_by(f64::total_cmp);
            let speed = steps.get(steps.len() / 2).copied().unwrap_or(0.0);
            let mid = ps[ps.len() / 2];
            let spread = ps
                .iter()
                .map(|p| (p.0.x - mid.0.x).hypot(p.0.y - mid.0.y))
                .fold(0.0, f64::max);
            if speed < 0.5 && spread < 3.0 {
                t.rest = Some(*mid);
            }
        }
        let statics = roadside(&sensor, &tracks, seed);
        Replay {
            frames,
            sensor,
            tracks,
            statics,
            ground: Ground {
                camber: 0.0,
                half_width: 1e4,
                roughness: 0.02,
                markings: Vec::new(),
                asphalt: Material::solid(0.31),
                paint: Material::solid(0.6),
                curbs: None,
            },
        }
    }

    fn sensor_pose(&self, k: usize) -> SensorPose {
        let (e, h, pitch) = self.sensor[k];
        let next = self.sensor[(k + 1).min(self.frames - 1)].0;
        let prev = self.sensor[k.saturating_sub(1)].0;
        let (a, b, span) = if k + 1 < self.frames {
            (e, next, DT)
        } else {
            (prev, e, DT)
        };
        let span = if self.frames > 1 { span } else { 1.0 };
        SensorPose {
            position: [e.x, e.y, h],
            yaw: e.yaw,
            pitch,
            roll: 0.0,
            velocity: [(b.x - a.x) / span, (b.y - a.y) / span, 0.0],
            yaw_rate: wrap_angle(b.yaw - a.yaw) / span,
        }
    }

    /// A track's scene object at frame k: at its label pose where labelled, else where a static
    /// one rests; moving during the sweep with its world velocity.
    fn object(&self, t: &TrackInfo, k: usize) -> Option<SceneObject> {
        let (pose, bottom) = t.world.get(&k).copied().or(t.rest)?;
        let (v, omega) = match (t.rest, t.world.get(&(k + 1)), t.world.get(&k)) {
            (None, Some(n), Some(c)) => (
                [(n.0.x - c.0.x) / DT, (n.0.y - c.0.y) / DT, 0.0],
                wrap_angle(n.0.yaw - c.0.yaw) / DT,
            ),
            _ => ([0.0; 3], 0.0),
        };
        let speed = v[0].hypot(v[1]);
        // Gait phase from the distance walked so far (the frame index stands in for it).
        let pose_art = match t.body {
            Body::Pedestrian { .. } => Pose {
                phase: (k as f64 * DT * speed / 1.4 * std::f64::consts::TAU)
                    % std::f64::consts::TAU,
                swing: (speed / 1.2).min(1.0),
            },
            Body::Cyclist { .. } => Pose {
                phase: (k as f64 * DT * speed / 5.0 * std::f64::consts::TAU)
                    % std::f64::consts::TAU,
                swing: 1.0,
            },
            _ => Pose {
                phase: 0.0,
                swing: 0.0,
            },
        };
        let motion = Motion {
            p0: [pose.x, pose.y, bottom],
            yaw0: pose.yaw,
            v,
            omega: omega.clamp(-1.5, 1.5),
        };
        Some(SceneObject::new(
            motion,
            actors::build(&t.body, t.dims, pose_art),
            None,
        ))
    }
}

/// Buildings, trees and poles along both sides of the ego path, clear of every object's
/// footprint over the whole scene and of the path itself.
fn roadside(
    sensor: &[(Pose2, f64, f64)],
    tracks: &BTreeMap<i64, TrackInfo>,
    seed: u64,
) -> Vec<SceneObject> {
    let mut rng = ChaCha8Rng::seed_from_u64(mix64(seed, 0x20ad_51de));
    // Occupancy on a 1 m grid: every object position (grown by its size and 1.5 m) and the
    // ego corridor (±5 m).
    let mut occupied = std::collections::HashSet::new();
    let mark = |x: f64, y: f64, r: f64, set: &mut std::collections::HashSet<(i64, i64)>| {
        let ri = r.ceil() as i64;
        let (cx, cy) = (x.floor() as i64, y.floor() as i64);
        for dx in -ri..=ri {
            for dy in -ri..=ri {
                if ((dx * dx + dy * dy) as f64).sqrt() <= r + 0.7 {
                    set.insert((cx + dx, cy + dy));
                }
            }
        }
    };
    for t in tracks.values() {
        let r = 0.5 * t.dims[0].max(t.dims[1]) + 1.5;
        for (p, _) in t.world.values() {
            mark(p.x, p.y, r, &mut occupied);
        }
    }
    for (e, _, _) in sensor {
        mark(e.x, e.y, 5.0, &mut occupied);
    }
    let free = |cx: f64,
                cy: f64,
                yaw: f64,
                l: f64,
                w: f64,
                occ: &std::collections::HashSet<(i64, i64)>| {
        let (s, c) = yaw.sin_cos();
        let mut u = -0.5 * l;
        while u <= 0.5 * l {
            let mut v = -0.5 * w;
            while v <= 0.5 * w {
                let x = cx + c * u - s * v;
                let y = cy + s * u + c * v;
                if occ.contains(&(x.floor() as i64, y.floor() as i64)) {
                    return false;
                }
                v += 0.8;
            }
            u += 0.8;
        }
        true
    };
    let mut out = Vec::new();
    // Path samples every 12 m of travel.
    let mut samples = Vec::new();
    let mut travelled = f64::INFINITY;
    for w in sensor.windows(2) {
        let (a, b) = (w[0].0, w[1].0);
        travelled += (b.x - a.x).hypot(b.y - a.y);
        if travelled >= 12.0 {
            samples.push(a);
            travelled = 0.0;
        }
    }
    if samples.is_empty()
        && let Some(s) = sensor.first()
    {
        samples.push(s.0);
    }
    // Before the start and after the end, extend the path straight on by 100 m.
    if let (Some(first), Some(last)) = (samples.first().copied(), samples.last().copied()) {
        for k in 1..=8 {
            let d = 12.0 * k as f64;
            samples.push(Pose2 {
                x: last.x + d * last.yaw.cos(),
                y: last.y + d * last.yaw.sin(),
                yaw: last.yaw,
            });
            samples.insert(
                0,
                Pose2 {
                    x: first.x - d * first.yaw.cos(),
                    y: first.y - d * first.yaw.sin(),
                    yaw: first.yaw,
                },
            );
        }
    }
    let mut placed = std::collections::HashSet::new();
    for s in &samples {
        let (sn, cs) = s.yaw.sin_cos();
        for side in [-1.0f64, 1.0] {
            // Front row: the nearest free offset from 8 m out; back row 25 m farther.
            for (row, (start, len, height)) in [
                (0, (8.0, 12.0, (6.0, 20.0))),
                (1, (33.0, 14.0, (8.0, 22.0))),
            ] {
                if !rng.random_bool(if row == 0 { 0.8 } else { 0.7 }) {
                    continue;
                }
                let depth = rng.random_range(6.0..10.0);
                let mut off: f64 = start;
                while off < start + 30.0 {
                    let lateral = side * (off + 0.5 * depth);
                    let (cx, cy) = (s.x - sn * lateral, s.y + cs * lateral);
                    if free(cx, cy, s.yaw, len, depth, &occupied) {
                        let key = ((cx / 6.0).round() as i64, (cy / 6.0).round() as i64);
                        if placed.insert(key) {
                            let h = rng.random_range(height.0..height.1);
                            let mut prim = Prim::cuboid(
                                [-0.5 * len, -0.5 * depth, -0.1],
                                [0.5 * len, 0.5 * depth, h],
                                Material::solid(rng.random_range(0.2..0.4)),
                            );
                            prim.windows = Some(WindowGrid {
                                glass: Material::glass(0.05, 0.6),
                                floor_height: rng.random_range(2.8..3.4),
                                window_height: rng.random_range(1.2..1.6),
                                column_period: rng.random_range(2.5..4.0),
                                window_width: rng.random_range(1.0..1.6),
                                run_axis: 0,
                                storefront: rng.random_bool(0.3),
                            });
                            out.push(SceneObject::new(
                                Motion::fixed([cx, cy, 0.0], s.yaw),
                                vec![prim],
                                None,
                            ));
                            mark(cx, cy, 0.0, &mut occupied);
                        }
                        break;
                    }
                    off += 2.0;
                }
            }
            // A tree or a pole between the road and the buildings, where free.
            let off = rng.random_range(6.5..9.0);
            let lateral = side * off;
            let along = rng.random_range(-6.0..6.0);
            let (cx, cy) = (
                s.x + cs * along - sn * lateral,
                s.y + sn * along + cs * lateral,
            );
            if free(cx, cy, 0.0, 1.0, 1.0, &occupied) {
                let prims = if rng.random_bool(0.6) {
                    let trunk = rng.random_range(2.0..3.0);
                    let crown = rng.random_range(1.5..3.5);
                    vec![
                        Prim::cylinder(
                            [cx, cy, 0.5 * trunk],
                            [0.0, 0.0, 1.0],
                            0.5 * trunk,
                            rng.random_range(0.1..0.3),
                            Material::solid(0.35),
                        ),
                        Prim::ellipsoid(
                            [cx, cy, trunk + 0.7 * crown],
                            [crown, crown, 0.8 * crown],
                            Material::porous(
                                rng.random_range(0.3..0.45),
                                rng.random_range(0.3..0.7),
                            ),
                        ),
                    ]
                } else {
                    let h = rng.random_range(3.0..9.0);
                    vec![Prim::cylinder(
                        [cx, cy, 0.5 * h],
                        [0.0, 0.0, 1.0],
                        0.5 * h,
                        rng.random_range(0.05..0.15),
                        Material::solid(0.3),
                    )]
                };
                out.push(SceneObject::new(Motion::fixed([0.0; 3], 0.0), prims, None));
            }
        }
    }
    out
}

/// Writes KITTI's test-split scenes (the configuration's `[splits] test`, 19–20) replayed from
/// the labels under `labels_dir` into `out_dir/training/`. The sensor is `opts.sensor` without
/// randomisation; `opts.seed` seeds bodies, materials and the roadside.
pub fn simulate_kitti_layout(
    opts: &SimOptions,
    labels_dir: &Path,
    out_dir: &Path,
    progress: bool,
) -> Result<SimReport> {
    let base = resolve_labels_root(labels_dir)?;
    let scenes: Vec<u32> = match &opts.scenes {
        Some(s) => s.clone(),
        None => opts.fixed_scenes.clone(),
    };
    if scenes.is_empty() {
        return Err(Error::InvalidArgument(
            "kitti-layout: no scenes to replay (set SimOptions::fixed_scenes to the test split, \
             [splits] test of the configuration)"
                .into(),
        ));
    }
    let seed = opts.seed.unwrap_or(opts.preset.seed());
    let mut sensor = opts.sensor.clone();
    sensor.randomisation = Randomisation::off();
    std::fs::create_dir_all(out_dir).map_err(|e| Error::io(out_dir, e))?;
    let start = Instant::now();
    let mut report = SimReport::default();
    let points = std::sync::atomic::AtomicU64::new(0);
    let mut plans = Vec::new();
    for &scene in &scenes {
        let label_path = base.join(format!("label_02/{scene:04}.txt"));
        let rows = read_label_file(&label_path)?;
        let calib_path = base.join(format!("calib/{scene:04}.txt"));
        let calib = if calib_path.is_file() {
            Calib::read(&calib_path)?
        } else {
            tracing::warn!(path = %calib_path.display(), "no calibration next to the labels; using the simulator's calibration of this scene");
            super::calib::sequence_calib(scene, mix64(seed, scene as u64 + 1))
        };
        plans.push((scene, rows, calib));
    }
    let total: usize = plans
        .iter()
        .map(|(_, r, _)| r.iter().map(|r| r.frame as usize + 1).max().unwrap_or(0))
        .sum();
    let bar = ProgressBar::new(total as u64);
    if !progress {
        bar.set_draw_target(ProgressDrawTarget::hidden());
    }
    bar.set_style(
        ProgressStyle::with_template("{msg} [{bar:40}] {pos}/{len} frames {per_sec} eta {eta}")
            .map_err(|e| Error::InvalidArgument(format!("progress template: {e}")))?,
    );
    for (scene, rows, calib) in plans {
        bar.set_message(format!("kitti-layout scene {scene:04}"));
        let scene_seed = mix64(seed, 0x4b17_0000 + scene as u64);
        let mut unit_rng = ChaCha8Rng::seed_from_u64(mix64(scene_seed, 0x5e75_0a11));
        let unit = SensorUnit::new(&sensor, &mut unit_rng);
        let replay = Replay::build(&rows, &calib, scene_seed, unit.config.height);
        (0..replay.frames)
            .into_par_iter()
            .map(|k| {
                let pose = replay.sensor_pose(k);
                let near = |o: &SceneObject| {
                    let b = o.world_bounds(sensor.sweep_seconds);
                    let cx = pose.position[0].clamp(b.min[0], b.max[0]);
                    let cy = pose.position[1].clamp(b.min[1], b.max[1]);
                    (cx - pose.position[0]).hypot(cy - pose.position[1]) < RENDER_RADIUS
                };
                let mut objects: Vec<SceneObject> =
                    replay.statics.iter().filter(|o| near(o)).cloned().collect();
                for t in replay.tracks.values() {
                    if let Some(o) = replay.object(t, k)
                        && near(&o)
                    {
                        objects.push(o);
                    }
                }
                let scene_k =
                    FrameScene::new(replay.ground.clone(), objects, pose, sensor.sweep_seconds);
                let poses = firing_poses(&unit, &scene_k);
                let key = mix64(scene_seed, 0xf00 + k as u64);
                let cloud = scan(&unit, &scene_k, &poses, &[], key).cloud;
                points.fetch_add(cloud.len() as u64, std::sync::atomic::Ordering::Relaxed);
                write_velodyne(&layout::velodyne_path(out_dir, scene, k as u32), &cloud)?;
                bar.inc(1);
                Ok(())
            })
            .collect::<Result<()>>()?;
        report.count_labelled(&rows);
        crate::kitti::write_label_file(&layout::label_path(out_dir, scene), &rows)?;
        calib.write(&layout::calib_path(out_dir, scene))?;
        report.sequences += 1;
        report.frames += replay.frames;
        tracing::debug!(
            scene,
            frames = replay.frames,
            static_tracks = replay.tracks.values().filter(|t| t.rest.is_some()).count(),
            "kitti-layout scene written"
        );
    }
    bar.finish_and_clear();
    report.wall_seconds = start.elapsed().as_secs_f64();
    report.points = points.into_inner();
    Ok(report)
}

/// The replayed ego path of one scene's labels (positions and headings per frame), for tests
/// and diagnostics: `(x, y, yaw)` in a world whose origin is the first frame's sensor.
pub fn ego_path(rows: &[LabelRow], calib: &Calib) -> Vec<[f64; 3]> {
    Replay::build(rows, calib, 0, 1.73)
        .sensor
        .iter()
        .map(|(e, _, _)| [e.x, e.y, e.yaw])
        .collect()
}

/// Whether each track of one scene's labels stands still in the replayed world (median speed
/// below 0.5 m/s and within 3 m of its middle position throughout), by track id.
pub fn static_tracks(rows: &[LabelRow], calib: &Calib) -> BTreeMap<i64, bool> {
    Replay::build(rows, calib, 0, 1.73)
        .tracks
        .iter()
        .map(|(id, t)| (*id, t.rest.is_some()))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn obj(track: i64, x: f64, y: f64, yaw: f64) -> Obj {
        Obj {
            track,
            class: ObjectClass::Car,
            bbox: Box3::new([x, y, -0.9], [4.0, 1.7, 1.5], yaw),
        }
    }

    #[test]
    fn a_forward_step_is_recovered_from_static_cars_despite_a_moving_one() {
        // The sensor moves 0.8 m forward and turns 0.02 rad: static objects move the other way.
        let truth = Step {
            theta: -0.02,
            t: [-0.8, 0.05],
        };
        let statics = [(10.0, 4.0, 0.1), (25.0, -5.0, 3.0), (40.0, 6.0, 1.5)];
        let a: Vec<Obj> = statics
            .iter()
            .enumerate()
            .map(|(i, (x, y, yaw))| obj(i as i64, *x, *y, *yaw))
            .chain([obj(9, 15.0, 0.0, 0.0)])
            .collect();
        let mut b: Vec<Obj> = statics
            .iter()
            .enumerate()
            .map(|(i, (x, y, yaw))| {
                let p = truth.apply([*x, *y]);
                obj(i as i64, p[0], p[1], yaw + truth.theta)
            })
            .collect();
        // A lead car moving with the ego: it looks static in the sensor frame.
        b.push(obj(9, 15.0, 0.0, 0.0));
        let s = estimate_step(&a, &b, Step::ZERO);
        assert!((s.theta - truth.theta).abs() < 1e-6, "{s:?}");
        assert!((s.t[0] - truth.t[0]).abs() < 1e-6 && (s.t[1] - truth.t[1]).abs() < 1e-6);
        let e = s.advance(Pose2 {
            x: 0.0,
            y: 0.0,
            yaw: 0.0,
        });
        assert!(e.x > 0.79 && e.yaw > 0.0, "{e:?}");
    }
}
