//! The ten-numbers statistics on the real HDL-64E scans (skips without ../shared): ring
//! recovery must find KITTI's 64 lasers and its measured elevation span.

use std::path::PathBuf;

#[test]
fn real_scans_give_kittis_ten_numbers() {
    let root =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data/kitti-object-samples");
    if !root.is_dir() {
        eprintln!("skipped: {} is absent", root.display());
        return;
    }
    let s = bevtrack::stats::compute(&root, 10).expect("stats");
    println!("{}", bevtrack::stats::render_table(&s));
    assert_eq!(s.frames_sampled, 3);
    assert!((115_000.0..127_000.0).contains(&s.points_per_frame.mean));
    assert_eq!(
        s.lasers.min, 64.0,
        "ring recovery found {} lasers",
        s.lasers.min
    );
    assert!(
        (s.elevation_top_deg - 2.65).abs() < 0.3,
        "top {}",
        s.elevation_top_deg
    );
    assert!(
        (s.elevation_bottom_deg + 23.63).abs() < 0.3,
        "bottom {}",
        s.elevation_bottom_deg
    );
    assert!((s.upper_step_deg - 0.338).abs() < 0.03 && (s.lower_step_deg - 0.490).abs() < 0.03);
    assert!(s.range_max <= 80.0 && s.range_min > 1.0);
    assert!(
        (-1.80..-1.55).contains(&s.ground_z),
        "ground {}",
        s.ground_z
    );
    assert!((0.2..0.32).contains(&s.reflectance_mean));
}
