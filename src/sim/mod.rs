//! The KITTI-grade HDL-64E scene simulator (docs/simulator.md). It plans procedural street
//! sequences, ray-casts every firing of the KITTI beam table against them and writes KITTI
//! tracking files through [`crate::kitti`], so simulated and real data share one loader.
//!
//! - [`sensor`]: beam table, firing pattern, drop/noise/reflectance models, domain randomisation.
//! - [`calib`]: per-sequence calibrations around KITTI's four calibration groups.
//! - [`geom`], [`bvh`], [`world`], [`scan`]: analytic primitives, acceleration, the sweep.
//! - [`actors`], [`scene`]: bodies and dimensions; streets, cross streets, lots and their plan.
//! - `traffic`: the actor kinds that populate a street, their motion modes and the ego.
//! - [`render`]: one frame's points and label observations; `label_rows` here turns them into
//!   labels (the annotator model).
//! - [`replay`]: the kitti-layout preset, real KITTI labels rendered by this sensor model.

pub mod actors;
pub mod bvh;
pub mod calib;
pub mod geom;
pub mod probe;
pub mod render;
pub mod replay;
pub mod scan;
pub mod scene;
pub mod sensor;
mod traffic;
pub mod world;

use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::geometry::wrap_angle;
use crate::kitti::{Calib, LabelRow, ObjectClass, layout, write_label_file, write_velodyne};
use geom::mix64;
use render::{Observation, render_frame};
use scene::{RoadKind, SequenceParams};
pub use sensor::{AzimuthPattern, Randomisation, SensorConfig, SensorUnit};

/// Named data-set sizes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Preset {
    /// 21 sequences of a few frames: seconds to generate, for tests and smoke runs.
    Tiny,
    /// The standard synthetic benchmark: 21 sequences, ~7,800 frames, fixed seeds.
    Bench,
    /// KITTI's own SOT test split (scenes 19–20): the object layout of the real labels under
    /// `--kitti-labels`, rendered by this sensor model in a procedural world (`replay`).
    KittiLayout,
}

impl Preset {
    pub fn seed(&self) -> u64 {
        match self {
            Preset::Tiny => 7,
            Preset::Bench | Preset::KittiLayout => 2019,
        }
    }
}

/// Bench sequence lengths (KITTI's, with the test scenes 19–20 sized so that train holds more
/// than 3× the test split's target frames), the road type / hard flag of each sequence (8 of 21
/// hard, ≈40 %) and whether the ego turns into a cross street (13 of the 19 urban sequences).
const BENCH_TABLE: [(usize, RoadKind, bool, bool); 21] = [
    (154, RoadKind::Residential, false, true),
    (447, RoadKind::City, true, true),
    (233, RoadKind::Residential, false, false),
    (144, RoadKind::City, false, true),
    (314, RoadKind::Highway, false, false),
    (297, RoadKind::City, true, false),
    (270, RoadKind::Residential, false, true),
    (800, RoadKind::City, false, true),
    (390, RoadKind::Residential, false, false),
    (803, RoadKind::City, true, true),
    (294, RoadKind::Highway, true, false),
    (373, RoadKind::City, false, true),
    (78, RoadKind::Residential, true, false),
    (340, RoadKind::City, false, true),
    (106, RoadKind::Residential, false, true),
    (376, RoadKind::City, false, false),
    (209, RoadKind::City, true, true),
    (145, RoadKind::City, false, true),
    (339, RoadKind::Residential, true, false),
    (880, RoadKind::City, false, true),
    (800, RoadKind::City, true, true),
];

const TINY_FRAMES: usize = 6;

#[derive(Debug, Clone)]
pub struct SimOptions {
    pub preset: Preset,
    /// Overrides the preset's seed.
    pub seed: Option<u64>,
    /// Number of sequences (ids 0..n); default 21.
    pub sequences: Option<u32>,
    /// Frames per sequence, overriding the preset's lengths.
    pub frames: Option<usize>,
    /// Sequence ids to write (None = all); each is generated exactly as in a full run.
    pub scenes: Option<Vec<u32>>,
    pub sensor: SensorConfig,
    /// Writes `R_rect = I` instead of KITTI's ≈0.5° rectifying rotation.
    pub identity_rect: bool,
    /// Leaves out a run of 1–4 velodyne files in about half the sequences, as KITTI lacks
    /// 0001/000177–000180 (labels stay). Off by default.
    pub drop_frames: bool,
    /// Scenes that keep the fixed sensor whatever `sensor.randomisation` says, and the scenes the
    /// kitti-layout preset replays: the test split of the configuration's `[splits]` (the CLI
    /// sets it; empty by default).
    pub fixed_scenes: Vec<u32>,
}

impl SimOptions {
    pub fn new(preset: Preset) -> SimOptions {
        SimOptions {
            preset,
            seed: None,
            sequences: None,
            frames: None,
            scenes: None,
            sensor: SensorConfig::default(),
            identity_rect: false,
            drop_frames: false,
            fixed_scenes: Vec::new(),
        }
    }

    /// Parameters of every sequence of the data set, before the scene selection.
    pub fn all_sequences(&self) -> Vec<SequenceParams> {
        let seed = self.seed.unwrap_or(self.preset.seed());
        let n = self.sequences.unwrap_or(21);
        (0..n)
            .map(|id| {
                let (len, road, hard, turn) = BENCH_TABLE[id as usize % BENCH_TABLE.len()];
                let frames = self.frames.unwrap_or(match self.preset {
                    Preset::Tiny => TINY_FRAMES,
                    Preset::Bench | Preset::KittiLayout => len,
                });
                SequenceParams {
                    id,
                    frames: frames.max(1),
                    road,
                    hard,
                    turn,
                    seed: mix64(seed, id as u64 + 1),
                }
            })
            .collect()
    }

    pub fn selected_sequences(&self) -> Vec<SequenceParams> {
        self.all_sequences()
            .into_iter()
            .filter(|p| self.scenes.as_ref().is_none_or(|s| s.contains(&p.id)))
            .collect()
    }

    /// The calibration of one sequence: drawn around KITTI's calibration group of that
    /// sequence (`calib`), `R_rect = I` with `identity_rect`.
    pub fn calib(&self, params: &SequenceParams) -> Calib {
        let mut c = calib::sequence_calib(params.id, params.seed);
        if self.identity_rect {
            c.r_rect = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
        }
        c
    }

    /// The sensor of one sequence: the configured one, without randomisation in the fixed
    /// (test-split) scenes.
    pub fn sensor_for(&self, params: &SequenceParams) -> SensorConfig {
        let mut s = self.sensor.clone();
        if self.fixed_scenes.contains(&params.id) {
            s.randomisation = Randomisation::off();
        }
        s
    }

    /// Frames of `params` whose velodyne file is left out (`drop_frames`).
    pub fn dropped_frames(&self, params: &SequenceParams) -> std::ops::Range<usize> {
        if !self.drop_frames || params.frames < 20 {
            return 0..0;
        }
        let h = mix64(params.seed, 0xd20f);
        if h.is_multiple_of(2) {
            return 0..0;
        }
        let len = 1 + (mix64(h, 1) % 4) as usize;
        let start = 10 + (mix64(h, 2) % (params.frames as u64 - 10 - len as u64)) as usize;
        start..start + len
    }
}

/// What a run wrote and how fast.
#[derive(Debug, Clone, Default)]
pub struct SimReport {
    pub sequences: usize,
    pub frames: usize,
    pub points: u64,
    pub wall_seconds: f64,
    /// Labelled frames per class name (Car, Van, Pedestrian, Cyclist, Truck).
    pub labelled_frames: BTreeMap<String, usize>,
}

impl SimReport {
    /// Counts the labelled rows of the object classes (Car, Van, Pedestrian, Cyclist, Truck).
    pub(crate) fn count_labelled(&mut self, rows: &[LabelRow]) {
        for r in rows {
            if matches!(
                r.class,
                ObjectClass::Car
                    | ObjectClass::Van
                    | ObjectClass::Pedestrian
                    | ObjectClass::Cyclist
                    | ObjectClass::Truck
            ) {
                *self
                    .labelled_frames
                    .entry(r.class.as_str().to_string())
                    .or_default() += 1;
            }
        }
    }
}

impl SimReport {
    pub fn frames_per_second(&self) -> f64 {
        if self.wall_seconds > 0.0 {
            self.frames as f64 / self.wall_seconds
        } else {
            0.0
        }
    }
}

/// Generates one sequence. `sink(frame, cloud)` receives every frame's cloud (from rayon
/// workers, in any order).
pub fn generate_sequence(
    params: &SequenceParams,
    sensor: &SensorConfig,
    calib: &Calib,
    sink: &(dyn Fn(usize, &crate::geometry::PointCloud) -> Result<()> + Sync),
    bar: Option<&ProgressBar>,
) -> Result<Vec<LabelRow>> {
    let plan = scene::plan(params);
    let mut unit_rng = ChaCha8Rng::seed_from_u64(mix64(params.seed, 0x5e75_0a11));
    let unit = SensorUnit::new(sensor, &mut unit_rng);
    let observations: Vec<Vec<Observation>> = (0..plan.frames())
        .into_par_iter()
        .map(|f| {
            let frame = render_frame(&plan, &unit, calib, f, mix64(params.seed, 0xf00 + f as u64));
            sink(f, &frame.cloud)?;
            if let Some(b) = bar {
                b.inc(1);
            }
            Ok(frame.observations)
        })
        .collect::<Result<_>>()?;
    // The start threshold is a property of the object's apparent size: scale it with the
    // firing density (a reduced or randomised sensor needs proportionally fewer rays).
    let start_rays =
        ((TRACK_START_RAYS as f64 * unit.n_firings() as f64 / 2150.0).round() as u32).max(1);
    Ok(label_rows(calib, &observations, params.hard, start_rays))
}

/// Visible returns an object needs before the annotators start its track: KITTI's boxes were
/// placed on the point cloud, so an object nobody can see points of is not labelled yet (it
/// becomes a label once it shows; docs/simulator.md#labels).
pub const TRACK_START_RAYS: u32 = 12;
/// The longest full occlusion (frames) that hard sequences label through; a longer one ends the
/// track, as does any full occlusion in normal sequences.
pub const MAX_HIDDEN_RUN: usize = 5;

/// Which candidate observations become labels (the annotator model): per actor and per
/// contiguous run of candidate frames, a track starts at the first frame with at least
/// [`TRACK_START_RAYS`] visible rays and ends at a full occlusion, except that hard sequences
/// label through full occlusions of up to [`MAX_HIDDEN_RUN`] frames after which the object
/// shows again. Returns (frame, observation index) pairs.
fn annotated(
    frames: &[Vec<Observation>],
    hard: bool,
    start_rays: u32,
) -> std::collections::BTreeSet<(usize, usize)> {
    let mut per_actor: BTreeMap<usize, Vec<(usize, usize, u32, bool)>> = BTreeMap::new();
    for (f, obs) in frames.iter().enumerate() {
        for (j, o) in obs.iter().enumerate() {
            if let Observation::Label {
                actor,
                visible_rays,
                hidden,
                ..
            } = o
            {
                per_actor
                    .entry(*actor)
                    .or_default()
                    .push((f, j, *visible_rays, *hidden));
            }
        }
    }
    let mut out = std::collections::BTreeSet::new();
    for list in per_actor.values() {
        let mut i = 0;
        while i < list.len() {
            let mut j = i;
            while j + 1 < list.len() && list[j + 1].0 == list[j].0 + 1 {
                j += 1;
            }
            let mut active = false;
            let mut k = i;
            while k <= j {
                let (f, idx, visible, hidden) = list[k];
                if !active {
                    if visible >= start_rays {
                        active = true;
                        out.insert((f, idx));
                    }
                    k += 1;
                } else if !hidden {
                    out.insert((f, idx));
                    k += 1;
                } else {
                    let mut m = k;
                    while m <= j && list[m].3 {
                        m += 1;
                    }
                    if hard && m - k <= MAX_HIDDEN_RUN && m <= j {
                        out.extend(list[k..m].iter().map(|e| (e.0, e.1)));
                    } else {
                        active = false;
                    }
                    k = m;
                }
            }
            i = j + 1;
        }
    }
    out
}

/// Track ids: one per contiguous labelled run of an actor (KITTI tracks have no gaps), in order
/// of first appearance; rows per frame: DontCare first, then by track id.
fn label_rows(
    calib: &Calib,
    frames: &[Vec<Observation>],
    hard: bool,
    start_rays: u32,
) -> Vec<LabelRow> {
    let keep = annotated(frames, hard, start_rays);
    let mut last_seen: BTreeMap<usize, (usize, i64)> = BTreeMap::new();
    let mut next_id = 0i64;
    let mut rows = Vec::new();
    for (f, obs) in frames.iter().enumerate() {
        let mut dont_care = Vec::new();
        let mut labels = Vec::new();
        for (j, o) in obs.iter().enumerate() {
            match o {
                Observation::DontCare { bbox2d } => {
                    dont_care.push(LabelRow::dont_care(f as u32, *bbox2d))
                }
                Observation::Label {
                    actor,
                    class,
                    truncated,
                    occluded,
                    bbox2d,
                    velo_box,
                    ..
                } => {
                    if !keep.contains(&(f, j)) {
                        continue;
                    }
                    let id = match last_seen.get(actor) {
                        Some(&(lf, id)) if lf + 1 == f => id,
                        _ => {
                            next_id += 1;
                            next_id - 1
                        }
                    };
                    last_seen.insert(*actor, (f, id));
                    let (xyz, ry) = calib.box_to_label_pose(velo_box, true);
                    labels.push(LabelRow {
                        frame: f as u32,
                        track_id: id,
                        class: *class,
                        truncated: *truncated as f64,
                        occluded: *occluded,
                        alpha: wrap_angle(ry - xyz[0].atan2(xyz[2])),
                        bbox2d: *bbox2d,
                        h: velo_box.h,
                        w: velo_box.w,
                        l: velo_box.l,
                        x: xyz[0],
                        y: xyz[1],
                        z: xyz[2],
                        rotation_y: ry,
                        score: None,
                    });
                }
            }
        }
        labels.sort_by_key(|r| r.track_id);
        let dont_care = merge_dont_care(dont_care);
        rows.extend(dont_care);
        rows.extend(labels);
    }
    rows
}

/// KITTI marks unlabelled far regions, not every far object: overlapping DontCare boxes merge.
fn merge_dont_care(mut rows: Vec<LabelRow>) -> Vec<LabelRow> {
    let overlaps =
        |a: &[f64; 4], b: &[f64; 4]| a[0] <= b[2] && b[0] <= a[2] && a[1] <= b[3] && b[1] <= a[3];
    let mut merged = true;
    while merged {
        merged = false;
        'outer: for i in 0..rows.len() {
            for j in i + 1..rows.len() {
                if overlaps(&rows[i].bbox2d, &rows[j].bbox2d) {
                    let (a, b) = (rows[i].bbox2d, rows[j].bbox2d);
                    rows[i].bbox2d = [
                        a[0].min(b[0]),
                        a[1].min(b[1]),
                        a[2].max(b[2]),
                        a[3].max(b[3]),
                    ];
                    rows.remove(j);
                    merged = true;
                    break 'outer;
                }
            }
        }
    }
    rows
}

/// Writes the selected sequences under `out_dir/training/` and reports throughput.
pub fn simulate(opts: &SimOptions, out_dir: &Path, progress: bool) -> Result<SimReport> {
    if opts.preset == Preset::KittiLayout {
        return Err(Error::InvalidArgument(
            "the kitti-layout preset replays real labels: use sim::replay::simulate_kitti_layout"
                .into(),
        ));
    }
    let seqs = opts.selected_sequences();
    if seqs.is_empty() {
        return Err(Error::InvalidArgument(
            "no sequences selected (check --sequences and --split)".into(),
        ));
    }
    std::fs::create_dir_all(out_dir).map_err(|e| Error::io(out_dir, e))?;
    let total: usize = seqs.iter().map(|s| s.frames).sum();
    let bar = ProgressBar::new(total as u64);
    if !progress {
        bar.set_draw_target(ProgressDrawTarget::hidden());
    }
    bar.set_style(
        ProgressStyle::with_template("{msg} [{bar:40}] {pos}/{len} frames {per_sec} eta {eta}")
            .map_err(|e| Error::InvalidArgument(format!("progress template: {e}")))?,
    );
    let start = Instant::now();
    let mut report = SimReport::default();
    let points = std::sync::atomic::AtomicU64::new(0);
    for params in &seqs {
        bar.set_message(format!("sequence {:04}", params.id));
        let id = params.id;
        let calib = opts.calib(params);
        let dropped = opts.dropped_frames(params);
        let sink = |f: usize, cloud: &crate::geometry::PointCloud| {
            if dropped.contains(&f) {
                return Ok(());
            }
            points.fetch_add(cloud.len() as u64, std::sync::atomic::Ordering::Relaxed);
            write_velodyne(&layout::velodyne_path(out_dir, id, f as u32), cloud)
        };
        let sensor = opts.sensor_for(params);
        let rows = generate_sequence(params, &sensor, &calib, &sink, Some(&bar))?;
        // A sequence whose every frame is empty of labels still needs its velodyne folder.
        std::fs::create_dir_all(
            layout::velodyne_path(out_dir, id, 0)
                .parent()
                .unwrap_or(out_dir),
        )
        .map_err(|e| Error::io(out_dir, e))?;
        report.count_labelled(&rows);
        write_label_file(&layout::label_path(out_dir, id), &rows)?;
        calib.write(&layout::calib_path(out_dir, id))?;
        report.sequences += 1;
        report.frames += params.frames;
        tracing::debug!(sequence = id, rows = rows.len(), "sequence written");
    }
    bar.finish_and_clear();
    report.wall_seconds = start.elapsed().as_secs_f64();
    report.points = points.into_inner();
    Ok(report)
}
