//! Label-level statistics of planned scenes (docs/simulator.md#acceptance-tests) on medium-size
//! sequences, from the scene planner directly (no ray casting needed for motion statistics).

use bevtrack::kitti::ObjectClass;
use bevtrack::sim::actors::sample_dims;
use bevtrack::sim::scene::plan;
use bevtrack::sim::{Preset, SimOptions};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

#[test]
fn car_static_share_and_moving_speed_match_kitti() {
    let mut opts = SimOptions::new(Preset::Bench);
    opts.frames = Some(150);
    let (mut total, mut parked) = (0usize, 0usize);
    let mut moving_speeds = Vec::new();
    // Urban sequences of both kinds (0: residential, 1: city hard, 3: city, 7: city).
    for params in opts
        .all_sequences()
        .into_iter()
        .filter(|p| [0, 1, 3, 7].contains(&p.id))
    {
        let plan = plan(&params);
        for (f, ego) in plan.ego.iter().enumerate() {
            for a in plan.actors.iter().filter(|a| a.class() == ObjectClass::Car) {
                let s = a.states[f];
                let (dx, dy) = (s.x - ego.x, s.y - ego.y);
                // Roughly what the front camera labels: ahead, within ±45°, within 50 m.
                if dx < 3.0 || dy.abs() > dx || dx.hypot(dy) > 50.0 {
                    continue;
                }
                total += 1;
                if s.v < 0.5 {
                    parked += 1;
                } else if s.v > 1.0 {
                    moving_speeds.push(s.v);
                }
            }
        }
    }
    let share = parked as f64 / total as f64;
    let speed = median(&mut moving_speeds);
    println!("car boxes {total}, static share {share:.2}, moving median {speed:.1} m/s");
    assert!((0.65..=0.80).contains(&share), "static share {share}");
    assert!((4.0..=8.0).contains(&speed), "moving median {speed}");
}

#[test]
fn sampled_dims_match_kitti_class_means() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    // (class, [l, w, h] mean, [l, w, h] std) from docs/simulator.md#actor-bodies-and-sizes.
    let table = [
        (ObjectClass::Car, [3.90, 1.62, 1.51], [0.42, 0.11, 0.12]),
        (ObjectClass::Van, [4.97, 1.90, 2.18], [0.83, 0.19, 0.38]),
        (
            ObjectClass::Pedestrian,
            [0.82, 0.68, 1.74],
            [0.23, 0.15, 0.13],
        ),
        (ObjectClass::Cyclist, [1.76, 0.63, 1.74], [0.14, 0.15, 0.11]),
    ];
    for (class, mean, sd) in table {
        let n = 2000;
        let mut sum = [0.0; 3];
        for _ in 0..n {
            let d = sample_dims(class, &mut rng);
            for k in 0..3 {
                sum[k] += d[k];
            }
        }
        for k in 0..3 {
            let m = sum[k] / n as f64;
            assert!(
                (m - mean[k]).abs() < sd[k],
                "{class:?} dim {k}: {m} vs {}",
                mean[k]
            );
        }
    }
}
