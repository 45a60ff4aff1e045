//! The Chamfer scorer and the exhaustive grid on real KITTI scans (the three object-benchmark
//! samples in ../shared): with the model taken from the scan itself and the search centred 1 m
//! and 10° away from a labelled object, no offset may beat the labelled box. This checks the crop
//! geometry on real label/calib conventions and that real clutter (ground, walls, nearby objects)
//! does not outscore the object. Skips when ../shared is absent.

use std::path::Path;

use bevtrack::config::Config;
use bevtrack::kitti::{Calib, ObjectClass, read_detection_label_file, read_velodyne};
use bevtrack::tracker::{
    CandidateScorer, ChamferScorer, ExhaustiveGrid, SearchRegion, apply_offset, crop_canonical,
    offset_of, resample_points,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

#[test]
fn labelled_objects_outscore_every_grid_offset() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/kitti-object-samples");
    if !root.exists() {
        println!("skipped: {} not present", root.display());
        return;
    }
    let cfg = Config::load(None).unwrap().tracker;
    let grid = ExhaustiveGrid::new(&cfg);
    let mut scorer = ChamferScorer::new(&cfg);
    let n = cfg.chamfer_points;
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut checked = 0;
    for id in ["000000", "000001", "000002"] {
        let t = root.join("training");
        let calib = Calib::read(&t.join(format!("calib/{id}.txt"))).unwrap();
        let rows = read_detection_label_file(&t.join(format!("label_2/{id}.txt"))).unwrap();
        let scan = read_velodyne(&t.join(format!("velodyne/{id}.bin"))).unwrap();
        for row in rows.iter().filter(|r| r.class != ObjectClass::DontCare) {
            let truth = calib.label_to_box(row, true);
            let model = crop_canonical(&scan, &truth, cfg.crop_scale);
            if model.len() < 50 {
                continue; // too far or occluded to carry a shape
            }
            // Reference such that the labelled box is the grid offset (+1 m, -1 m, +10°).
            let reference = apply_offset(&truth, &[0.0, 0.0, -10.0]);
            let reference = apply_offset(&reference, &[-1.0, 1.0, 0.0]);
            let candidates: Vec<_> = grid
                .offsets(147)
                .iter()
                .map(|o| apply_offset(&reference, o))
                .collect();
            let region = SearchRegion::new(&scan, &candidates, cfg.crop_scale);
            let shapes: Vec<_> = candidates
                .iter()
                .map(|c| region.candidate_shape(c, cfg.crop_scale, n, &mut rng))
                .collect();
            let scores = scorer
                .score(&resample_points(&model, n, &mut rng), &shapes)
                .unwrap();
            let best = (0..scores.len())
                .max_by(|&a, &b| scores[a].total_cmp(&scores[b]))
                .unwrap();
            let off = offset_of(&reference, &candidates[best]);
            println!(
                "{id} {} at {:.1} m, {} points: best offset {off:.2?}, score {:.3}",
                row.class,
                truth.x.hypot(truth.y),
                model.len(),
                scores[best]
            );
            assert!(
                (off[0] - 1.0).abs() < 1e-6 && (off[1] + 1.0).abs() < 1e-6,
                "{id}: best offset {off:?} instead of the labelled box"
            );
            assert!(
                (off[2] - 10.0).abs() < 1e-6,
                "{id}: best yaw offset {off:?}"
            );
            checked += 1;
        }
    }
    assert!(checked >= 2, "only {checked} objects with enough points");
}
