//! The class model sets on the three real HDL-64E scans in ../shared (test-only use of KITTI
//! data): what one frame can show about the gap between simulated and real LIDAR. For each
//! labelled Car, Van, Pedestrian or Cyclist, the tracker is started on the labelled box of the
//! scan (its model is the object's own crop) and stepped on the same scan from a previous box
//! N(0, 1 m) off in x and y. Each trial records whether RPN top-16 holds a box on the object and
//! whether the 3D Siamese scorer, and the Chamfer distance on the same proposals, pick one.
//! Prints the figures; skips without ../shared or without the model sets.

use std::path::Path;

use bevtrack::compose::build_class_tracker;
use bevtrack::geometry::{Box3, iou3d};
use bevtrack::kitti::{Calib, ObjectClass, read_detection_label_file, read_velodyne};
use bevtrack::learned::{ModelSets, default_models_dir};
use bevtrack::tracker::{Aggregation, ScorerKind, SearchKind, TrackerOptions, crop_canonical};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use crate::learned_support::config;

/// Trials per labelled object.
const TRIALS: usize = 24;
/// A box "on the object": the overlap the success curve's midpoint stands for.
const ON_OBJECT_IOU: f64 = 0.5;

fn options(scorer: ScorerKind) -> TrackerOptions {
    TrackerOptions {
        search: SearchKind::Rpn,
        candidates: 16,
        aggregation: Aggregation::All,
        scorer,
    }
}

#[derive(Default)]
struct Tally {
    trials: usize,
    recalled: usize,
    siamese_on: usize,
    chamfer_on: usize,
}

impl Tally {
    fn share(n: usize, of: usize) -> f64 {
        100.0 * n as f64 / of.max(1) as f64
    }
}

/// One labelled object of a scan, with its class.
struct Labelled {
    class: ObjectClass,
    truth: Box3,
    scan: bevtrack::geometry::PointCloud,
}

fn labelled_objects(root: &Path) -> Vec<Labelled> {
    let t = root.join("training");
    let mut out = Vec::new();
    for id in ["000000", "000001", "000002"] {
        let calib = Calib::read(&t.join(format!("calib/{id}.txt"))).expect("calib");
        let rows = read_detection_label_file(&t.join(format!("label_2/{id}.txt"))).expect("labels");
        let scan = read_velodyne(&t.join(format!("velodyne/{id}.bin"))).expect("scan");
        for row in rows.iter().filter(|r| ObjectClass::SOT.contains(&r.class)) {
            out.push(Labelled {
                class: row.class,
                truth: calib.label_to_box(row, true),
                scan: scan.clone(),
            });
        }
    }
    out
}

#[test]
fn class_sets_on_real_scans_from_previous_boxes_a_metre_off() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/kitti-object-samples");
    if !root.exists() {
        println!("skipped: {} not present", root.display());
        return;
    }
    let dir = default_models_dir();
    let cfg = config();
    let Ok(sets) = ModelSets::open(&dir, &cfg, 1) else {
        println!("skipped: no model sets in {}", dir.display());
        return;
    };
    let offset = Normal::new(0.0, 1.0).expect("a normal distribution");
    let mut by_class: Vec<(ObjectClass, Tally)> = Vec::new();
    for (k, obj) in labelled_objects(&root).iter().enumerate() {
        let points = crop_canonical(&obj.scan, &obj.truth, cfg.tracker.crop_scale).len();
        if points < 20 {
            continue; // too far or occluded for a model to carry a shape
        }
        let mut tally = Tally::default();
        let mut rng = ChaCha8Rng::seed_from_u64(k as u64);
        for trial in 0..TRIALS {
            let mut previous = obj.truth;
            previous.x += offset.sample(&mut rng);
            previous.y += offset.sample(&mut rng);
            let mut picks = [false; 2];
            let mut recalled = false;
            for (i, scorer) in [ScorerKind::Siamese, ScorerKind::Chamfer]
                .into_iter()
                .enumerate()
            {
                let mut tracker =
                    build_class_tracker(&cfg.tracker, &options(scorer), Some(&sets), obj.class)
                        .expect("a learned tracker of the class's set");
                tracker.start(&obj.truth, &obj.scan, trial as u64);
                let out = tracker
                    .step(&obj.scan, Some(&previous))
                    .expect("a step on a real scan");
                assert_eq!(out.candidates.len(), 16, "RPN top-16");
                assert!(out.scores.iter().all(|s| s.is_finite()), "{:?}", out.scores);
                picks[i] = iou3d(&out.pred, &obj.truth) >= ON_OBJECT_IOU;
                // Both runs see the same proposals: the RPN does not depend on the scorer.
                let any = out
                    .candidates
                    .iter()
                    .any(|c| iou3d(c, &obj.truth) >= ON_OBJECT_IOU);
                if i == 1 {
                    assert_eq!(any, recalled, "the proposals differ between scorers");
                }
                recalled = any;
            }
            tally.trials += 1;
            tally.recalled += usize::from(recalled);
            tally.siamese_on += usize::from(picks[0]);
            tally.chamfer_on += usize::from(picks[1]);
        }
        println!(
            "{} at {:.1} m, {points} points: RPN top-16 holds a box on it {:.0} %, 3D Siamese picks one {:.0} %, Chamfer {:.0} % ({} trials)",
            obj.class,
            obj.truth.x.hypot(obj.truth.y),
            Tally::share(tally.recalled, tally.trials),
            Tally::share(tally.siamese_on, tally.trials),
            Tally::share(tally.chamfer_on, tally.trials),
            tally.trials
        );
        match by_class.iter_mut().find(|(c, _)| *c == obj.class) {
            Some((_, t)) => {
                t.trials += tally.trials;
                t.recalled += tally.recalled;
                t.siamese_on += tally.siamese_on;
                t.chamfer_on += tally.chamfer_on;
            }
            None => by_class.push((obj.class, tally)),
        }
    }
    let cars = by_class
        .iter()
        .find(|(c, _)| *c == ObjectClass::Car)
        .map(|(_, t)| t)
        .expect("the scans hold labelled cars with points");
    // A floor, not a figure: a previous box a metre off is the easy case the RPN is trained
    // for; a recall below half on real cars means the sets or the real-scan geometry broke.
    assert!(
        Tally::share(cars.recalled, cars.trials) >= 50.0,
        "RPN top-16 recall on the real cars {:.0} %",
        Tally::share(cars.recalled, cars.trials)
    );
}
