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
    /// Median points inside Car boxes at ≈10/20/40/60 m (bins 5–15, 15–25, 30–50, 50–70 m).
    pub car_points_by_distance: [Option<f64>; 4],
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
            car_points[bin].push(cloud.count_in(&o.bbox) as f64);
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
    s.car_points_by_distance = car_points.map(|mut v| median(&mut v));
    if !s.range_min.is_finite() {
        s.range_min = f64::NAN;
    }
    Ok(s)
}

fn opt(v: Option<f64>, fmt: impl Fn(f64) -> String) -> String {
    v.map(fmt).unwrap_or_else(|| "n/a".to_string())
}

/// The ten numbers as a Markdown table: this data set beside KITTI (docs/simulator.md#ten-numbers).
pub fn render_table(s: &DatasetStats) -> String {
    let pct = |v: f64| format!("{:.0} %", 100.0 * v);
    let rows: Vec<(&str, String, &str)> = vec![
        (
            "points per frame",
            format!(
                "{:.0} (min {:.0}, max {:.0})",
                s.points_per_frame.mean, s.points_per_frame.min, s.points_per_frame.max
            ),
            "115,384 / 120,268 / 126,891",
        ),
        (
            "lasers; elevation span; upper / lower step",
            format!(
                "{:.0}; {:+.2}° … {:+.2}°; {:.3}° / {:.3}°",
                s.lasers.mean,
                s.elevation_top_deg,
                s.elevation_bottom_deg,
                s.upper_step_deg,
                s.lower_step_deg
            ),
            "64; +2.65° … −23.63°; 0.338° / 0.490°",
        ),
        (
            "firings per laser (p99); median azimuth step",
            format!(
                "{:.0}; {:.3}°",
                s.firings_per_laser_max, s.azimuth_step_median_deg
            ),
            "≈2,150 (max 2,157); 0.179° (mean 0.167°)",
        ),
        (
            "range min / max",
            format!("{:.2} m / {:.2} m", s.range_min, s.range_max),
            "≈1.46 m / 80.0 m",
        ),
        (
            "ground z (sensor height)",
            format!("{:.2} m", s.ground_z),
            "−1.66 … −1.70 m",
        ),
        (
            "reflectance mean; zeros; mean at 50–80 m",
            format!(
                "{:.3}; {}; {:.3}",
                s.reflectance_mean,
                pct(s.reflectance_zero_fraction),
                s.reflectance_mean_50_80
            ),
            "0.25–0.28; 8.5–10.4 %; ≈0.03",
        ),
        (
            "Car points at 10 / 20 / 40 / 60 m (median)",
            s.car_points_by_distance
                .iter()
                .map(|v| opt(*v, |x| format!("{x:.0}")))
                .collect::<Vec<_>>()
                .join(" / "),
            "≈2,000 / 500 / 110 / 50 (side view)",
        ),
        (
            "Car box h, w, l",
            opt(s.car_dims_hwl.map(|_| 0.0), |_| {
                let d = s.car_dims_hwl.unwrap_or_default();
                format!(
                    "{:.2}±{:.2}, {:.2}±{:.2}, {:.2}±{:.2}",
                    d[0].0, d[0].1, d[1].0, d[1].1, d[2].0, d[2].1
                )
            }),
            "1.51±0.12, 1.62±0.11, 3.90±0.42",
        ),
        (
            "occluded ≥ 2: Car / Van / Ped / Cyclist",
            s.heavy_occlusion
                .iter()
                .map(|v| opt(*v, pct))
                .collect::<Vec<_>>()
                .join(" / "),
            "20 % / 40 % / 15 % / 5 %",
        ),
        (
            "Car tracklet length median / mean / p90",
            opt(s.car_tracklet_length.map(|t| t.0), |_| {
                let (m, mean, p90) = s.car_tracklet_length.unwrap_or_default();
                format!("{m:.0} / {mean:.1} / {p90:.0}")
            }),
            "31 / 47 / 82",
        ),
    ];
    let mut out = format!(
        "Ten numbers ({} layout, {} frames sampled)\n\n| quantity | this data set | KITTI |\n|---|---|---|\n",
        s.layout, s.frames_sampled
    );
    for (q, v, k) in rows {
        out.push_str(&format!("| {q} | {v} | {k} |\n"));
    }
    out
}
