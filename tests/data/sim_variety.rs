//! Scene variety and domain randomisation (docs/simulator.md#scene-model,
//! docs/simulator.md#domain-randomisation): turning egos, parking lots, per-sequence
//! calibrations, dropped frames, and randomised sensors that stay seeded and leave the test split
//! alone.

use std::path::Path;

use bevtrack::config::Config;
use bevtrack::kitti::{Calib, ObjectClass, layout, read_label_file};
use bevtrack::sim::scene::plan;
use bevtrack::sim::{Preset, Randomisation, SimOptions, simulate};

#[test]
fn turning_sequences_turn_and_streets_have_lots_and_cross_rows() {
    let mut opts = SimOptions::new(Preset::Bench);
    opts.frames = Some(600);
    let seqs = opts.all_sequences();
    let mut turned = 0;
    let mut lots = 0;
    for p in seqs.iter().filter(|p| [0, 3, 7, 19, 20].contains(&p.id)) {
        let plan = plan(p);
        lots += plan.layout.lots.len();
        if let Some(turn) = plan.layout.ego_turn {
            let end = plan.ego.last().expect("frames");
            if (end.yaw.abs() - std::f64::consts::FRAC_PI_2).abs() < 0.05 {
                turned += 1;
                // The ego ends up in the cross street's lane, far from the main street.
                assert!(
                    (end.x - turn.x).abs() < 0.5 * plan.layout.cross_width,
                    "{end:?}"
                );
            }
            // Lot stalls hold parked vehicles across the road axis.
            let across = plan
                .actors
                .iter()
                .filter(|a| a.states[0].v == 0.0 && a.states[0].yaw.sin().abs() > 0.6)
                .count();
            assert!(across > 0, "sequence {}: no vehicle parked across", p.id);
        }
        // The ego never stands still for most of the sequence (KITTI's stands 6 % of the time).
        let stopped = plan.ego.iter().filter(|e| e.v < 0.3).count();
        assert!(
            stopped * 4 < plan.ego.len(),
            "sequence {} stopped {stopped}",
            p.id
        );
    }
    assert!(turned >= 3, "only {turned} of 5 turning sequences turned");
    assert!(lots > 0);
}

#[test]
fn sequences_get_their_own_calibration_and_dropped_frames_keep_labels() {
    let dir = tempfile::tempdir().expect("tempdir");
    let mut o = SimOptions::new(Preset::Tiny);
    o.frames = Some(30);
    o.scenes = Some(vec![3, 14, 19, 20]);
    o.drop_frames = true;
    o.sensor.firings_per_laser = 200;
    let root = dir.path().join("d");
    simulate(&o, &root, false).expect("simulate");
    let calib = |s: u32| Calib::read(&layout::calib_path(&root, s)).expect("calib");
    let (c3, c14, c19, c20) = (calib(3), calib(14), calib(19), calib(20));
    assert_ne!(c19, c20);
    // KITTI's calibration groups: 0–13 and 14–17 have different focal lengths.
    assert!(
        (c3.p[2][0] - c14.p[2][0]).abs() > 10.0,
        "{} {}",
        c3.p[2][0],
        c14.p[2][0]
    );
    let mut dropped = 0;
    for s in [3u32, 14, 19, 20] {
        let present = (0..30u32)
            .filter(|f| layout::velodyne_path(&root, s, *f).is_file())
            .count();
        let labels = read_label_file(&layout::label_path(&root, s)).expect("labels");
        assert!(labels.iter().any(|r| r.class != ObjectClass::DontCare));
        assert!(present >= 26, "scene {s}: {present} scans");
        dropped += 30 - present;
    }
    assert!(dropped > 0, "drop_frames left every scan in place");
}

#[test]
fn randomisation_is_seeded_and_spares_the_test_split() {
    let dir = tempfile::tempdir().expect("tempdir");
    let run = |name: &str, randomise: bool| {
        let mut o = SimOptions::new(Preset::Tiny);
        o.frames = Some(1);
        o.scenes = Some(vec![5, 19]);
        o.fixed_scenes = Config::load(None).expect("config").splits.test;
        if randomise {
            o.sensor.randomisation = Randomisation {
                beam_dropout: 0.2,
                intensity_gain_sigma: 0.3,
                range_noise_scale: (2.0, 3.0),
                height_jitter: 0.1,
                pitch_jitter_deg: 0.5,
                density_scale: (0.5, 0.6),
            };
        }
        let root = dir.path().join(name);
        simulate(&o, &root, false).expect("simulate");
        root
    };
    let bytes =
        |root: &Path, s: u32| std::fs::read(layout::velodyne_path(root, s, 0)).expect("bin");
    let (plain, a, b) = (run("plain", false), run("a", true), run("b", true));
    assert_eq!(bytes(&a, 5), bytes(&b, 5), "randomisation is seeded");
    assert_ne!(
        bytes(&plain, 5),
        bytes(&a, 5),
        "a training scene is randomised"
    );
    assert!(
        bytes(&a, 5).len() < bytes(&plain, 5).len() * 7 / 10,
        "density and dead lasers thin the scan"
    );
    assert_eq!(
        bytes(&plain, 19),
        bytes(&a, 19),
        "the test split keeps the fixed sensor"
    );
    assert!(Randomisation::off().is_off() && !Randomisation::training().is_off());
}

#[test]
fn every_bench_sequence_plans_for_many_seeds() {
    // Planning draws every street, lot, row and route from the seed: no draw may fail.
    for seed in 1u64..=24 {
        let mut opts = SimOptions::new(Preset::Bench);
        opts.seed = Some(seed);
        // Short sequences for most seeds, the bench lengths (longer streets, more blocks) for a
        // few.
        if seed > 3 {
            opts.frames = Some(120);
        }
        for p in opts.all_sequences() {
            let plan = plan(&p);
            assert_eq!(plan.frames(), p.frames, "seed {seed} sequence {}", p.id);
            assert!(plan.ego.iter().all(|e| e.x.is_finite() && e.y.is_finite()));
        }
    }
}
