//! Data-set statistics: the "ten numbers" (docs/simulator.md#ten-numbers) of any KITTI-format
//! data set (tracking layout, simulated or real; or the object-benchmark layout of the real
//! sample scans), printed beside KITTI's measured values.

mod rings;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::error::{Error, Result};
use crate::geometry::{Box3, PointCloud};
use crate::kitti::{Calib, Dataset, ObjectClass, layout, read_detection_label_file, read_velodyne};

pub use rings::{azimuth_deg, elevation_deg, split_rings};

/// One labelled object of a sampled frame.
#[derive(Debug, Clone)]
struct Labelled {
    class: ObjectClass,
    bbox: Box3,
    occluded: i32,
    truncated: f64,
}

impl Labelled {
    /// Fully visible and inside the image: the boxes row 7 compares with the spec's model.
    fn fully_visible(&self) -> bool {
        self.occluded == 0 && self.truncated == 0.0
    }

    /// Angle between the line of sight and the box's length axis, folded to [0°, 90°]: 0 seen
    /// from the rear or the front, 90 from the side.
    fn view_deg(&self) -> f64 {
        let sight = self.bbox.y.atan2(self.bbox.x);
        crate::geometry::wrap_angle(sight - self.bbox.yaw)
            .sin()
            .abs()
            .asin()
            .to_degrees()
    }
}

/// Distances of the spec's two-box car model (§3.8: 3.9 × 1.6 × 1.56 m, glass kept 35 %, KITTI's
/// beams, calibrated on a real car at 35 m) and its points in the box from the rear, at 45° and
/// from the side.
const MODEL_DISTANCES: [f64; 8] = [5.0, 10.0, 15.0, 20.0, 30.0, 40.0, 50.0, 60.0];
const MODEL_POINTS: [[f64; 8]; 3] = [
    [4770.0, 1150.0, 500.0, 250.0, 113.0, 51.0, 37.0, 25.0],
    [6550.0, 1940.0, 940.0, 455.0, 197.0, 110.0, 76.0, 50.0],
    [6870.0, 2050.0, 940.0, 500.0, 200.0, 106.0, 86.0, 47.0],
];

/// The model's points in a car box at horizontal distance `d` seen at `view_deg` (0 rear, 90
/// side): log-log in distance (1/d² beyond the table), linear in the view angle between the
/// rear, 45° and side columns.
pub fn model_car_points(d: f64, view_deg: f64) -> f64 {
    let at = |row: &[f64; 8]| -> f64 {
        let d = d.max(MODEL_DISTANCES[0]);
        if d >= MODEL_DISTANCES[7] {
            return row[7] * (MODEL_DISTANCES[7] / d).powi(2);
        }
        let i = MODEL_DISTANCES.partition_point(|x| *x <= d).clamp(1, 7);
        let (d0, d1) = (MODEL_DISTANCES[i - 1], MODEL_DISTANCES[i]);
        let t = (d / d0).ln() / (d1 / d0).ln();
        (row[i - 1].ln() + t * (row[i].ln() - row[i - 1].ln())).exp()
    };
    let v = view_deg.clamp(0.0, 90.0);
    let (a, b, t) = if v <= 45.0 {
        (&MODEL_POINTS[0], &MODEL_POINTS[1], v / 45.0)
    } else {
        (&MODEL_POINTS[1], &MODEL_POINTS[2], (v - 45.0) / 45.0)
    };
    at(a) * (1.0 - t) + at(b) * t
}

/// The frames the sensor statistics sample, with their labels.
struct FrameSample {
    velodyne: PathBuf,
    objects: Vec<Labelled>,
}

/// Label-level facts that need whole tracks (tracking layout only).
#[derive(Debug, Clone, Default)]
struct TrackFacts {
    car_track_lengths: Vec<f64>,
    car_dims_per_track: Vec<[f64; 3]>,
}

#[derive(Debug, Clone, Default)]
pub struct DatasetStats {
    pub layout: String,
    pub frames_sampled: usize,
    pub points_per_frame: Summary,
    pub lasers: Summary,
    pub elevation_top_deg: f64,
    pub elevation_bottom_deg: f64,
    pub upper_step_deg: f64,
    pub lower_step_deg: f64,
    pub firings_per_laser_max: f64,
    pub azimuth_step_median_deg: f64,
    pub range_min: f64,
    pub range_max: f64,
    pub ground_z: f64,
    pub reflectance_mean: f64,
    pub reflectance_zero_fraction: f64,
    pub reflectance_mean_50_80: f64,
    /// Median points inside fully visible (occluded 0, untruncated) Car boxes at ≈10/20/40/60 m
    /// (bins 5–15, 15–25, 30–50, 50–70 m), how many boxes each bin holds, and the median of the
    /// spec's two-box model for the same boxes (their distances and views).
    pub car_points_by_distance: [Option<f64>; 4],
    pub car_points_boxes: [usize; 4],
    pub car_points_model: [Option<f64>; 4],
    /// Share of the pooled boxes seen from the side or obliquely (view ≥ 45°).
    pub car_points_side_share: Option<f64>,
    /// The same medians over every Car box (any view, any occlusion), for reference.
    pub car_points_all_boxes: [Option<f64>; 4],
    pub car_dims_hwl: Option<[(f64, f64); 3]>,
    /// Share of boxes with occluded ≥ 2 for Car, Van, Pedestrian, Cyclist.
    pub heavy_occlusion: [Option<f64>; 4],
    pub car_tracklet_length: Option<(f64, f64, f64)>,
}

#[derive(Debug, Clone, Copy, Default)]
pub struct Summary {
    pub mean: f64,
    pub min: f64,
    pub max: f64,
}

impl Summary {
    fn of(values: &[f64]) -> Summary {
        if values.is_empty() {
            return Summary::default();
        }
        Summary {
            mean: values.iter().sum::<f64>() / values.len() as f64,
            min: values.iter().copied().fold(f64::INFINITY, f64::min),
            max: values.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        }
    }
}

fn median(values: &mut [f64]) -> Option<f64> {
    quantile(values, 0.5)
}

fn quantile(values: &mut [f64], q: f64) -> Option<f64> {
    if values.is_empty() {
        return None;
    }
    values.sort_by(f64::total_cmp);
    let idx = ((values.len() - 1) as f64 * q).round() as usize;
    Some(values[idx])
}

fn mean_std(values: &[f64]) -> (f64, f64) {
    let n = values.len().max(1) as f64;
    let mean = values.iter().sum::<f64>() / n;
    let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
    (mean, var.sqrt())
}

const OCCLUSION_CLASSES: [ObjectClass; 4] = [
    ObjectClass::Car,
    ObjectClass::Van,
    ObjectClass::Pedestrian,
    ObjectClass::Cyclist,
];

/// Samples up to `max_frames` frames evenly and computes the ten numbers.
pub fn compute(root: &Path, max_frames: usize) -> Result<DatasetStats> {
    if !root.is_dir() {
        return Err(Error::invalid_file(
            root,
            "data set directory does not exist",
        ));
    }
    let (layout_name, frames, occlusion, tracks) = if layout::label_dir(root).is_dir() {
        tracking_samples(root, max_frames)?
    } else if root.join("training/label_2").is_dir() {
        object_samples(root, max_frames)?
    } else {
        return Err(Error::invalid_file(
            root,
            "neither training/label_02 (KITTI tracking) nor training/label_2 (KITTI object) found",
        ));
    };
    let mut stats = sensor_stats(&frames)?;
    stats.layout = layout_name;
    stats.heavy_occlusion = occlusion;
    if let Some(t) = tracks {
        let mut lengths = t.car_track_lengths.clone();
        if !lengths.is_empty() {
            let mean = lengths.iter().sum::<f64>() / lengths.len() as f64;
            stats.car_tracklet_length = Some((
                median(&mut lengths).unwrap_or(0.0),
                mean,
                quantile(&mut lengths, 0.9).unwrap_or(0.0),
            ));
        }
        stats.car_dims_hwl = dims(&t.car_dims_per_track);
    } else {
        let per_box: Vec<[f64; 3]> = frames
            .iter()
            .flat_map(|f| f.objects.iter())
            .filter(|o| o.class == ObjectClass::Car)
            .map(|o| [o.bbox.h, o.bbox.w, o.bbox.l])
            .collect();
        stats.car_dims_hwl = dims(&per_box);
    }
    Ok(stats)
}

fn dims(hwl: &[[f64; 3]]) -> Option<[(f64, f64); 3]> {
    if hwl.is_empty() {
        return None;
    }
    Some(std::array::from_fn(|k| {
        mean_std(&hwl.iter().map(|d| d[k]).collect::<Vec<_>>())
    }))
}

type Samples = (
    String,
    Vec<FrameSample>,
    [Option<f64>; 4],
    Option<TrackFacts>,
);

fn occlusion_shares(counts: &BTreeMap<ObjectClass, (usize, usize)>) -> [Option<f64>; 4] {
    OCCLUSION_CLASSES.map(|c| {
        counts
            .get(&c)
            .filter(|(n, _)| *n > 0)
            .map(|(n, heavy)| *heavy as f64 / *n as f64)
    })
}

fn tracking_samples(root: &Path, max_frames: usize) -> Result<Samples> {
    let ds = Dataset::open(root, true)?;
    let mut all_frames: Vec<(u32, u32)> = Vec::new();
    let mut occ: BTreeMap<ObjectClass, (usize, usize)> = BTreeMap::new();
    let mut tracks = TrackFacts::default();
    let mut labels_by_frame: BTreeMap<(u32, u32), Vec<Labelled>> = BTreeMap::new();
    for &scene in ds.scenes() {
        let rows = ds.labels(scene)?;
        let calib = ds.calib(scene)?;
        let mut car_tracks: BTreeMap<i64, (usize, [f64; 3])> = BTreeMap::new();
        for r in &rows {
            if r.class == ObjectClass::DontCare {
                continue;
            }
            let e = occ.entry(r.class).or_default();
            e.0 += 1;
            e.1 += usize::from(r.occluded >= 2);
            if r.class == ObjectClass::Car {
                let t = car_tracks.entry(r.track_id).or_insert((0, [r.h, r.w, r.l]));
                t.0 += 1;
            }
            labels_by_frame
                .entry((scene, r.frame))
                .or_default()
                .push(Labelled {
                    class: r.class,
                    bbox: calib.label_to_box(r, true),
                    occluded: r.occluded,
                    truncated: r.truncated,
                });
        }
        for (len, d) in car_tracks.values() {
            tracks.car_track_lengths.push(*len as f64);
            tracks.car_dims_per_track.push(*d);
        }
        let dir = layout::velodyne_path(root, scene, 0)
            .parent()
            .map(Path::to_path_buf)
            .unwrap_or_default();
        if let Ok(entries) = std::fs::read_dir(&dir) {
            for e in entries.flatten() {
                let name = e.file_name().to_string_lossy().into_owned();
                if let Some(frame) = name
                    .strip_suffix(".bin")
                    .and_then(|s| s.parse::<u32>().ok())
                {
                    all_frames.push((scene, frame));
                }
            }
        }
    }
    all_frames.sort_unstable();
    let frames = evenly(&all_frames, max_frames)
        .into_iter()
        .map(|(scene, frame)| FrameSample {
            velodyne: layout::velodyne_path(root, scene, frame),
            objects: labels_by_frame.remove(&(scene, frame)).unwrap_or_default(),
        })
        .collect();
    Ok((
        "KITTI tracking".into(),
        frames,
        occlusion_shares(&occ),
        Some(tracks),
    ))
}

fn object_samples(root: &Path, max_frames: usize) -> Result<Samples> {
    let vdir = root.join("training/velodyne");
    let entries = std::fs::read_dir(&vdir).map_err(|e| Error::io(&vdir, e))?;
    let mut ids: Vec<String> = entries
        .flatten()
        .filter_map(|e| {
            e.file_name()
                .to_string_lossy()
                .strip_suffix(".bin")
                .map(str::to_string)
        })
        .collect();
    ids.sort();
    let mut occ: BTreeMap<ObjectClass, (usize, usize)> = BTreeMap::new();
    let mut frames = Vec::new();
    for id in evenly(&ids, max_frames) {
        let calib = Calib::read(&root.join(format!("training/calib/{id}.txt")))?;
        let rows = read_detection_label_file(&root.join(format!("training/label_2/{id}.txt")))?;
        let mut objects = Vec::new();
        for r in rows.iter().filter(|r| r.class != ObjectClass::DontCare) {
            let e = occ.entry(r.class).or_default();
            e.0 += 1;
            e.1 += usize::from(r.occluded >= 2);
            objects.push(Labelled {
                class: r.class,
                bbox: calib.label_to_box(r, true),
                occluded: r.occluded,
                // Detection labels store truncation as a fraction: "not truncated" is below 0.05.
                truncated: if r.truncated < 0.05 { 0.0 } else { r.truncated },
            });
        }
        frames.push(FrameSample {
            velodyne: vdir.join(format!("{id}.bin")),
            objects,
        });
    }
    Ok(("KITTI object".into(), frames, occlusion_shares(&occ), None))
}

fn evenly<T: Clone>(items: &[T], n: usize) -> Vec<T> {
    if items.len() <= n || n == 0 {
        return items.to_vec();
    }
    (0..n).map(|i| items[i * items.len() / n].clone()).collect()
}

fn range(p: &[f32; 4]) -> f64 {
    ((p[0] * p[0] + p[1] * p[1] + p[2] * p[2]) as f64).sqrt()
}

fn sensor_stats(frames: &[FrameSample]) -> Result<DatasetStats> {
    let mut s = DatasetStats {
        frames_sampled: frames.len(),
        range_min: f64::INFINITY,
        ..Default::default()
    };
    let (mut counts, mut laser_counts) = (Vec::new(), Vec::new());
    let (mut tops, mut bottoms, mut upper, mut lower) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let (mut firings, mut az_steps, mut ground) = (Vec::new(), Vec::new(), Vec::new());
    let (mut refl_sum, mut refl_zero, mut refl_n) = (0.0, 0usize, 0usize);
    let (mut far_sum, mut far_n) = (0.0, 0usize);
    let mut car_points: [Vec<f64>; 4] = Default::default();
    let mut car_points_all: [Vec<f64>; 4] = Default::default();
    let mut car_model: [Vec<f64>; 4] = Default::default();
    let (mut pooled, mut pooled_side) = (0usize, 0usize);
    for f in frames {
        let cloud: PointCloud = read_velodyne(&f.velodyne)?;
        counts.push(cloud.len() as f64);
        for p in &cloud.points {
            let r = range(p);
            s.range_min = s.range_min.min(r);
            s.range_max = s.range_max.max(r);
            refl_sum += p[3] as f64;
            refl_zero += usize::from(p[3] == 0.0);
            refl_n += 1;
            if (50.0..80.0).contains(&r) {
                far_sum += p[3] as f64;
                far_n += 1;
            }
        }
        let rings = split_rings(&cloud.points);
        laser_counts.push(rings.len() as f64);
        let elevations: Vec<f64> = rings
            .iter()
            .filter_map(|r| {
                // Far points pin the elevation best (the laser sits a few cm off the origin);
                // the lowest lasers see only the ground within ~5 m, so fall back to them.
                let ring = &cloud.points[r.clone()];
                let mut far: Vec<f64> = ring
                    .iter()
                    .filter(|p| range(p) > 10.0)
                    .map(elevation_deg)
                    .collect();
                if far.len() < 20 {
                    far = ring
                        .iter()
                        .filter(|p| range(p) > 2.0)
                        .map(elevation_deg)
                        .collect();
                }
                median(&mut far)
            })
            .collect();
        for r in &rings {
            firings.push(r.len() as f64);
            let pts = &cloud.points[r.clone()];
            for w in pts.windows(2) {
                let d = (azimuth_deg(&w[1]) - azimuth_deg(&w[0])).rem_euclid(360.0);
                if d < 5.0 {
                    az_steps.push(d);
                }
            }
        }
        if elevations.len() == 64 {
            tops.push(elevations[0]);
            bottoms.push(elevations[63]);
            upper.push((elevations[0] - elevations[31]) / 31.0);
            lower.push((elevations[32] - elevations[63]) / 31.0);
        }
        // Ground height: the lowest return per 1 m cell at 5–20 m, median over cells.
        let mut cells: BTreeMap<(i32, i32), f64> = BTreeMap::new();
        for p in &cloud.points {
            let rxy = ((p[0] * p[0] + p[1] * p[1]) as f64).sqrt();
            if (5.0..20.0).contains(&rxy) {
                let key = (p[0].floor() as i32, p[1].floor() as i32);
                let z = p[2] as f64;
                cells.entry(key).and_modify(|m| *m = m.min(z)).or_insert(z);
            }
        }
        let mut minima: Vec<f64> = cells.into_values().collect();
        if let Some(m) = median(&mut minima) {
            ground.push(m);
        }
        for o in f.objects.iter().filter(|o| o.class == ObjectClass::Car) {
            let d = (o.bbox.x * o.bbox.x + o.bbox.y * o.bbox.y).sqrt();
            let bin = match d {
                d if (5.0..15.0).contains(&d) => 0,
                d if (15.0..25.0).contains(&d) => 1,
                d if (30.0..50.0).contains(&d) => 2,
                d if (50.0..70.0).contains(&d) => 3,
                _ => continue,
            };
            let n = cloud.count_in(&o.bbox) as f64;
            car_points_all[bin].push(n);
            if o.fully_visible() {
                let view = o.view_deg();
                car_points[bin].push(n);
                car_model[bin].push(model_car_points(d, view));
                pooled += 1;
                pooled_side += usize::from(view >= 45.0);
            }
        }
    }
    s.points_per_frame = Summary::of(&counts);
    s.lasers = Summary::of(&laser_counts);
    s.elevation_top_deg = median(&mut tops).unwrap_or(f64::NAN);
    s.elevation_bottom_deg = median(&mut bottoms).unwrap_or(f64::NAN);
    s.upper_step_deg = median(&mut upper).unwrap_or(f64::NAN);
    s.lower_step_deg = median(&mut lower).unwrap_or(f64::NAN);
    s.firings_per_laser_max = quantile(&mut firings, 0.99).unwrap_or(0.0);
    s.azimuth_step_median_deg = median(&mut az_steps).unwrap_or(f64::NAN);
    s.ground_z = median(&mut ground).unwrap_or(f64::NAN);
    let n = refl_n.max(1) as f64;
    s.reflectance_mean = refl_sum / n;
    s.reflectance_zero_fraction = refl_zero as f64 / n;
    s.reflectance_mean_50_80 = if far_n > 0 {
        far_sum / far_n as f64
    } else {
        f64::NAN
    };
    s.car_points_boxes = std::array::from_fn(|i| car_points[i].len());
    s.car_points_model = car_model.map(|mut v| median(&mut v));
    s.car_points_side_share = (pooled > 0).then(|| pooled_side as f64 / pooled as f64);
    s.car_points_by_distance = car_points.map(|mut v| median(&mut v));
    s.car_points_all_boxes = car_points_all.map(|mut v| median(&mut v));
    if !s.range_min.is_finite() {
        s.range_min = f64::NAN;
    }
    Ok(s)
}

fn opt(v: Option<f64>, fmt: impl Fn(f64) -> String) -> String {
    v.map(fmt).unwrap_or_else(|| "n/a".to_string())
}

/// Whether a value lies in `[lo, hi]`.
fn within(v: f64, lo: f64, hi: f64) -> bool {
    v.is_finite() && v >= lo && v <= hi
}

/// Within `rel` (a fraction) of `target`.
fn near(v: f64, target: f64, rel: f64) -> bool {
    within(v, target * (1.0 - rel), target * (1.0 + rel))
}

/// The default tolerance where the spec gives none (docs/simulator.md#ten-numbers).
const REL: f64 = 0.15;

/// One row of the ten numbers: the value here, KITTI's, the tolerance and whether it holds
/// (`None`: not measurable on this data set).
#[derive(Debug, Clone)]
pub struct Row {
    pub quantity: &'static str,
    pub value: String,
    pub kitti: &'static str,
    pub tolerance: &'static str,
    pub pass: Option<bool>,
}

/// All checks of a list must hold; any unmeasurable one makes the row unmeasurable.
fn all(checks: &[Option<bool>]) -> Option<bool> {
    checks.iter().try_fold(true, |acc, c| c.map(|c| acc && c))
}

/// The ten numbers with their tolerances (docs/simulator.md#ten-numbers): the spec's where it
/// gives one (§6 validation checklist), 15 % of KITTI's value where it does not.
pub fn rows(s: &DatasetStats) -> Vec<Row> {
    let pct = |v: f64| format!("{:.0} %", 100.0 * v);
    let measured = |v: f64| v.is_finite();
    let points = &s.points_per_frame;
    let cp = &s.car_points_by_distance;
    // Each bin against the model for the same boxes: within 15 %; at 20 m the spec's 350–600
    // window scaled the same way; at 60 m down to a quarter (dark paint, §2.5). A bin needs five
    // boxes to count.
    let car_checks: Vec<Option<bool>> = (0..4)
        .map(|i| {
            let (Some(v), Some(m)) = (cp[i], s.car_points_model[i]) else {
                return None;
            };
            if s.car_points_boxes[i] < 5 {
                return None;
            }
            let (lo, hi) = match i {
                1 => (350.0 / 500.0, 600.0 / 500.0),
                3 => (0.25, 1.0 + REL),
                _ => (1.0 - REL, 1.0 + REL),
            };
            Some(within(v / m, lo, hi))
        })
        .collect();
    let dims = s.car_dims_hwl;
    let dims_check = dims.map(|d| {
        let kitti = [(1.51, 0.12), (1.62, 0.11), (3.90, 0.42)];
        d.iter()
            .zip(kitti)
            .all(|((m, sd), (km, ks))| (m - km).abs() <= ks && near(*sd, ks, REL))
    });
    let occ_targets = [0.20, 0.40, 0.15, 0.05];
    let occ_checks: Vec<Option<bool>> = s
        .heavy_occlusion
        .iter()
        .zip(occ_targets)
        .map(|(v, t)| v.map(|v| (v - t).abs() <= 0.10))
        .collect();
    let track_check = s
        .car_tracklet_length
        .map(|(m, mean, p90)| near(m, 31.0, 0.30) && near(mean, 47.2, REL) && near(p90, 82.0, REL));
    vec![
        Row {
            quantity: "points per frame",
            value: format!(
                "{:.0} (min {:.0}, max {:.0})",
                points.mean, points.min, points.max
            ),
            kitti: "115,384 / 120,268 / 126,891",
            tolerance: "mean 105,000–135,000",
            pass: measured(points.mean).then(|| within(points.mean, 105_000.0, 135_000.0)),
        },
        Row {
            quantity: "lasers; elevation span; upper / lower step",
            value: format!(
                "{:.0}; {:+.2}° … {:+.2}°; {:.3}° / {:.3}°",
                s.lasers.mean,
                s.elevation_top_deg,
                s.elevation_bottom_deg,
                s.upper_step_deg,
                s.lower_step_deg
            ),
            kitti: "64; +2.65° … −23.63°; 0.338° / 0.490°",
            tolerance: "64; span ±0.1°; steps ±0.02°",
            pass: measured(s.elevation_top_deg).then(|| {
                s.lasers.mean.round() == 64.0
                    && (s.elevation_top_deg - 2.65).abs() <= 0.1
                    && (s.elevation_bottom_deg + 23.63).abs() <= 0.1
                    && (s.upper_step_deg - 0.338).abs() <= 0.02
                    && (s.lower_step_deg - 0.490).abs() <= 0.02
            }),
        },
        Row {
            quantity: "firings per laser (p99); median azimuth step",
            value: format!(
                "{:.0}; {:.3}°",
                s.firings_per_laser_max, s.azimuth_step_median_deg
            ),
            kitti: "≈2,150 (max 2,157); 0.179° (mean 0.167°)",
            tolerance: "1,828–2,160; step ±15 %",
            pass: measured(s.azimuth_step_median_deg).then(|| {
                within(s.firings_per_laser_max, 2_150.0 * (1.0 - REL), 2_160.0)
                    && near(s.azimuth_step_median_deg, 0.179, REL)
            }),
        },
        Row {
            quantity: "range min / max",
            value: format!("{:.2} m / {:.2} m", s.range_min, s.range_max),
            kitti: "≈1.46 m / 80.0 m",
            tolerance: "min > 1.4 m, max ≤ 80 m",
            pass: measured(s.range_min).then_some(s.range_min > 1.4 && s.range_max <= 80.0),
        },
        Row {
            quantity: "ground z (sensor height)",
            value: format!("{:.2} m", s.ground_z),
            kitti: "−1.66 … −1.70 m",
            tolerance: "±15 %",
            pass: measured(s.ground_z)
                .then(|| within(-s.ground_z, 1.66 * (1.0 - REL), 1.70 * (1.0 + REL))),
        },
        Row {
            quantity: "reflectance mean; zeros; mean at 50–80 m",
            value: format!(
                "{:.3}; {}; {:.3}",
                s.reflectance_mean,
                pct(s.reflectance_zero_fraction),
                s.reflectance_mean_50_80
            ),
            kitti: "0.25–0.28; 8.5–10.4 %; ≈0.03",
            tolerance: "0.22–0.30; zeros ±15 %; far mean < 0.08",
            pass: measured(s.reflectance_mean).then(|| {
                within(s.reflectance_mean, 0.22, 0.30)
                    && within(
                        s.reflectance_zero_fraction,
                        0.085 * (1.0 - REL),
                        0.104 * (1.0 + REL),
                    )
                    && s.reflectance_mean_50_80.is_finite()
                    && s.reflectance_mean_50_80 < 0.08
            }),
        },
        Row {
            quantity: "Car points at 10 / 20 / 40 / 60 m (median, fully visible boxes)",
            value: format!(
                "{} (model for these boxes {}; boxes {}; side/oblique {}; all boxes {})",
                cp.iter()
                    .map(|v| opt(*v, |x| format!("{x:.0}")))
                    .collect::<Vec<_>>()
                    .join(" / "),
                s.car_points_model
                    .iter()
                    .map(|v| opt(*v, |x| format!("{x:.0}")))
                    .collect::<Vec<_>>()
                    .join(" / "),
                s.car_points_boxes
                    .iter()
                    .map(|n| n.to_string())
                    .collect::<Vec<_>>()
                    .join("/"),
                opt(s.car_points_side_share, pct),
                s.car_points_all_boxes
                    .iter()
                    .map(|v| opt(*v, |x| format!("{x:.0}")))
                    .collect::<Vec<_>>()
                    .join(" / ")
            ),
            kitti: "≈2,000 / 500 / 110 / 50 (two-box model, side view; rear ≈1,150 / 250 / 51 / 25)",
            tolerance: "model for the same boxes ±15 %; 20 m ×0.7–1.2; 60 m ×0.25–1.15",
            pass: all(&car_checks),
        },
        Row {
            quantity: "Car box h, w, l",
            value: opt(s.car_dims_hwl.map(|_| 0.0), |_| {
                let d = s.car_dims_hwl.unwrap_or_default();
                format!(
                    "{:.2}±{:.2}, {:.2}±{:.2}, {:.2}±{:.2}",
                    d[0].0, d[0].1, d[1].0, d[1].1, d[2].0, d[2].1
                )
            }),
            kitti: "1.51±0.12, 1.62±0.11, 3.90±0.42",
            tolerance: "means ±1σ; σ ±15 %",
            pass: dims_check,
        },
        Row {
            quantity: "occluded ≥ 2: Car / Van / Ped / Cyclist",
            value: s
                .heavy_occlusion
                .iter()
                .map(|v| opt(*v, pct))
                .collect::<Vec<_>>()
                .join(" / "),
            kitti: "20 % / 40 % / 15 % / 5 %",
            tolerance: "±10 points each",
            pass: all(&occ_checks),
        },
        Row {
            quantity: "Car tracklet length median / mean / p90",
            value: opt(s.car_tracklet_length.map(|t| t.0), |_| {
                let (m, mean, p90) = s.car_tracklet_length.unwrap_or_default();
                format!("{m:.0} / {mean:.1} / {p90:.0}")
            }),
            kitti: "31 / 47 / 82",
            tolerance: "median ±30 %; mean, p90 ±15 %",
            pass: track_check,
        },
    ]
}

/// The ten numbers as a Markdown table: this data set beside KITTI, the tolerance and a
/// pass/fail column (docs/simulator.md#ten-numbers).
pub fn render_table(s: &DatasetStats) -> String {
    let rows = rows(s);
    let passed = rows.iter().filter(|r| r.pass == Some(true)).count();
    let measured = rows.iter().filter(|r| r.pass.is_some()).count();
    let mut out = format!(
        "Ten numbers ({} layout, {} frames sampled): {passed} of {measured} measurable rows within tolerance\n\n| # | quantity | this data set | KITTI | tolerance | check |\n|---|---|---|---|---|---|\n",
        s.layout, s.frames_sampled
    );
    for (i, r) in rows.iter().enumerate() {
        let check = match r.pass {
            Some(true) => "pass",
            Some(false) => "FAIL",
            None => "n/a",
        };
        out.push_str(&format!(
            "| {} | {} | {} | {} | {} | {check} |\n",
            i + 1,
            r.quantity,
            r.value,
            r.kitti,
            r.tolerance
        ));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_car_model_reproduces_the_spec_table_and_interpolates() {
        assert!((model_car_points(20.0, 90.0) - 500.0).abs() < 1e-9);
        assert!((model_car_points(40.0, 0.0) - 51.0).abs() < 1e-9);
        assert!((model_car_points(60.0, 45.0) - 50.0).abs() < 1e-9);
        let mid = model_car_points(25.0, 90.0);
        assert!(mid < 500.0 && mid > 200.0, "{mid}");
        let quarter = model_car_points(40.0, 22.5);
        assert!((quarter - 80.5).abs() < 1e-9, "{quarter}");
        assert!((model_car_points(120.0, 90.0) - 47.0 / 4.0).abs() < 1e-9);
    }
}
