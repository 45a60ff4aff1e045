//! Synthetic tracking scenes for tests and speed measurements: an object seen as the box faces
//! that look at the sensor (the "L" of a car in LIDAR), moving over a ground plane with clutter.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use super::TrackerOptions;
use super::confidence::{CALIBRATION_FORMAT, Calibration, FEATURE_COUNT, FEATURE_NAMES, FitInfo};
use crate::geometry::{Box3, PointCloud};

/// `n` points on the faces of `bbox` that face `sensor` (outward normal towards it), spread by
/// area, with Gaussian noise of `noise` m. A box seen from the side gives an L in BEV.
pub fn visible_surface_points(
    bbox: &Box3,
    sensor: [f64; 3],
    n: usize,
    noise: f64,
    rng: &mut ChaCha8Rng,
) -> Vec<[f32; 4]> {
    let (hl, hw, hh) = (0.5 * bbox.l, 0.5 * bbox.w, 0.5 * bbox.h);
    let s = bbox.to_local(sensor);
    // (axis, sign, area) of each face in the canonical frame.
    let faces: Vec<(usize, f64, f64)> = [
        (0, 1.0, bbox.w * bbox.h),
        (0, -1.0, bbox.w * bbox.h),
        (1, 1.0, bbox.l * bbox.h),
        (1, -1.0, bbox.l * bbox.h),
        (2, 1.0, bbox.l * bbox.w),
    ]
    .into_iter()
    .filter(|&(axis, sign, _)| {
        let half = [hl, hw, hh][axis];
        sign * s[axis] > half
    })
    .collect();
    if faces.is_empty() {
        return Vec::new();
    }
    let total: f64 = faces.iter().map(|f| f.2).sum();
    (0..n)
        .map(|_| {
            let mut pick = rng.random::<f64>() * total;
            let mut face = faces[faces.len() - 1];
            for f in &faces {
                if pick < f.2 {
                    face = *f;
                    break;
                }
                pick -= f.2;
            }
            let mut q = [
                rng.random_range(-hl..=hl),
                rng.random_range(-hw..=hw),
                rng.random_range(-hh..=hh),
            ];
            q[face.0] = face.1 * [hl, hw, hh][face.0];
            for v in &mut q {
                *v += noise * rng.sample::<f64, _>(StandardNormal);
            }
            let p = bbox.to_world(q);
            [p[0] as f32, p[1] as f32, p[2] as f32, 0.5]
        })
        .collect()
}

/// A scene of `frames` frames: a 4 × 1.7 × 1.5 m car driving `speed` m per frame along its
/// heading (turning `yaw_rate_deg` per frame), seen from a sensor at the origin, over a ground
/// plane of `ground_points` points in a square of half side `extent`, with static clutter boxes
/// kept at least 4 m away from the car's path.
#[derive(Debug, Clone)]
pub struct SceneSpec {
    pub frames: usize,
    pub speed: f64,
    pub yaw_rate_deg: f64,
    pub object_points: usize,
    pub ground_points: usize,
    pub clutter_boxes: usize,
    pub points_per_clutter_box: usize,
    pub extent: f64,
}

impl Default for SceneSpec {
    fn default() -> Self {
        SceneSpec {
            frames: 20,
            speed: 0.5,
            yaw_rate_deg: 1.0,
            object_points: 400,
            ground_points: 4000,
            clutter_boxes: 12,
            points_per_clutter_box: 150,
            extent: 30.0,
        }
    }
}

/// Ground-truth boxes and frames of a synthetic sequence.
#[derive(Debug, Clone)]
pub struct Sequence {
    pub boxes: Vec<Box3>,
    pub frames: Vec<PointCloud>,
}

pub fn moving_object_sequence(spec: &SceneSpec, seed: u64) -> Sequence {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let sensor = [0.0, 0.0, 0.0];
    let ground_z = -1.73;
    let start = Box3::new([8.0, 4.0, ground_z + 0.75], [4.0, 1.7, 1.5], 0.3);
    let boxes: Vec<Box3> = (0..spec.frames)
        .scan(start, |b, _| {
            let current = *b;
            *b = b.offset(spec.speed, 0.0, 0.0, spec.yaw_rate_deg.to_radians());
            Some(current)
        })
        .collect();
    let near_path = |x: f64, y: f64| {
        boxes
            .iter()
            .any(|b| (b.x - x).powi(2) + (b.y - y).powi(2) < 16.0)
    };
    let mut clutter = Vec::new();
    while clutter.len() < spec.clutter_boxes {
        let (x, y) = (
            rng.random_range(-spec.extent..spec.extent),
            rng.random_range(-spec.extent..spec.extent),
        );
        if near_path(x, y) || x * x + y * y < 9.0 {
            continue;
        }
        let size = [
            rng.random_range(0.3..4.0),
            rng.random_range(0.3..2.0),
            rng.random_range(0.5..3.0),
        ];
        clutter.push(Box3::new(
            [x, y, ground_z + 0.5 * size[2]],
            size,
            rng.random_range(-3.1..3.1),
        ));
    }
    let frames = boxes
        .iter()
        .map(|b| {
            let mut points = visible_surface_points(b, sensor, spec.object_points, 0.02, &mut rng);
            for c in &clutter {
                points.extend(visible_surface_points(
                    c,
                    sensor,
                    spec.points_per_clutter_box,
                    0.02,
                    &mut rng,
                ));
            }
            for _ in 0..spec.ground_points {
                let (x, y) = (
                    rng.random_range(-spec.extent..spec.extent),
                    rng.random_range(-spec.extent..spec.extent),
                );
                if b.contains([x, y, b.z], 1.0) {
                    continue; // the car hides the ground under it
                }
                let z = ground_z - 0.05 + 0.02 * rng.sample::<f64, _>(StandardNormal);
                points.push([x as f32, y as f32, z as f32, 0.1]);
            }
            PointCloud::new(points)
        })
        .collect();
    Sequence { boxes, frames }
}

/// [`moving_object_sequence`] with the object hidden (its points removed) on the frames of
/// `hidden`: a car behind an occluder, for the lost-target tests.
pub fn occluded_sequence(spec: &SceneSpec, hidden: std::ops::Range<usize>, seed: u64) -> Sequence {
    let mut seq = moving_object_sequence(spec, seed);
    let frames = seq.frames.len();
    for k in hidden.filter(|&k| k < frames) {
        let object = seq.boxes[k];
        seq.frames[k] = PointCloud::new(
            seq.frames[k]
                .points
                .iter()
                .filter(|p| !object.contains(PointCloud::xyz(p), 1.1))
                .copied()
                .collect(),
        );
    }
    seq
}

/// A hand-made calibration for tests: it trusts a box by the points its crop holds, an even
/// chance at ln(1 + n) = 4.5 (89 points), where a synthetic car gives hundreds and bare ground
/// a dozen.
pub fn points_calibration(class: &str, tracker: TrackerOptions) -> Calibration {
    let mut weights = vec![0.0; FEATURE_COUNT];
    if let Some(k) = FEATURE_NAMES.iter().position(|n| *n == "log_points") {
        weights[k] = 4.0;
    }
    Calibration {
        format: CALIBRATION_FORMAT,
        class: class.to_string(),
        tracker,
        graphs: Default::default(),
        on_target_iou: 0.3,
        features: FEATURE_NAMES.iter().map(|s| s.to_string()).collect(),
        mean: vec![0.0; FEATURE_COUNT],
        scale: vec![1.0; FEATURE_COUNT],
        weights,
        bias: -18.0,
        map: Vec::new(),
        fitted: FitInfo {
            command: "by hand (tracker::synthetic::points_calibration)".to_string(),
            split: "none".to_string(),
            data_fingerprint: "none".to_string(),
            frames: 0,
            on_target_frames: 0,
            auroc: None,
            ece: None,
            l2: 0.0,
            cv_auroc: None,
        },
    }
}
