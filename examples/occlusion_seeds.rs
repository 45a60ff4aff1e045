//! Row 9 of the ten numbers (share of boxes with occluded ≥ 2 per class) and the Car tracklet
//! lengths (row 10) of the bench test split over several seeds, from the labels alone, with a
//! quarter of the firings per laser for speed (visible fractions do not depend on the density;
//! docs/simulator.md#the-ten-numbers-before-and-after-issue-14). Two sequences are a small
//! sample: one seed's figure scatters widely, the mean over seeds is the simulator's expectation.
//!
//!     cargo run --release --example occlusion_seeds -- [seed ...]   # default 2019 1 2 3 4

use std::collections::BTreeMap;

use bevtrack::kitti::ObjectClass;
use bevtrack::sim::{Preset, SimOptions, generate_sequence};

const CLASSES: [ObjectClass; 4] = [
    ObjectClass::Car,
    ObjectClass::Van,
    ObjectClass::Pedestrian,
    ObjectClass::Cyclist,
];

/// (heavily occluded, all) boxes per class and the Car tracklet lengths of one seed.
struct SeedFigures {
    occluded: BTreeMap<&'static str, (usize, usize)>,
    car_lengths: Vec<usize>,
}

fn run_seed(seed: u64) -> Result<SeedFigures, Box<dyn std::error::Error>> {
    let mut opts = SimOptions::new(Preset::Bench);
    opts.seed = Some(seed);
    opts.scenes = Some(vec![19, 20]);
    opts.sensor.firings_per_laser = 2150 / 4;
    let mut figures = SeedFigures {
        occluded: BTreeMap::new(),
        car_lengths: Vec::new(),
    };
    for params in opts.selected_sequences() {
        let calib = opts.calib(&params);
        let rows = generate_sequence(&params, &opts.sensor, &calib, &|_, _| Ok(()), None)?;
        let mut tracks: BTreeMap<i64, usize> = BTreeMap::new();
        for r in &rows {
            if !CLASSES.contains(&r.class) {
                continue;
            }
            let e = figures.occluded.entry(r.class.as_str()).or_default();
            e.0 += usize::from(r.occluded >= 2);
            e.1 += 1;
            if r.class == ObjectClass::Car {
                *tracks.entry(r.track_id).or_default() += 1;
            }
        }
        figures.car_lengths.extend(tracks.into_values());
    }
    Ok(figures)
}

fn percent(heavy: usize, all: usize) -> f64 {
    100.0 * heavy as f64 / all.max(1) as f64
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let seeds: Vec<u64> = std::env::args()
        .skip(1)
        .map(|a| a.parse())
        .collect::<Result<_, _>>()?;
    let seeds = if seeds.is_empty() {
        vec![2019, 1, 2, 3, 4]
    } else {
        seeds
    };
    let mut sums = [0.0f64; 4];
    println!("| seed | Car | Van | Pedestrian | Cyclist | Car tracklets median / mean / p90 |");
    println!("|---|---|---|---|---|---|");
    for &seed in &seeds {
        let f = run_seed(seed)?;
        let mut cells = Vec::new();
        for (k, c) in CLASSES.iter().enumerate() {
            let (heavy, all) = f.occluded.get(c.as_str()).copied().unwrap_or((0, 0));
            let p = percent(heavy, all);
            sums[k] += p;
            cells.push(format!("{p:.0} % of {all}"));
        }
        let mut l = f.car_lengths;
        l.sort_unstable();
        let n = l.len().max(1);
        let mean = l.iter().sum::<usize>() as f64 / n as f64;
        let at = |q: f64| {
            l.get(((l.len() as f64 - 1.0) * q).round() as usize)
                .copied()
        };
        println!(
            "| {seed} | {} | {:?} / {mean:.1} / {:?} |",
            cells.join(" | "),
            at(0.5).unwrap_or(0),
            at(0.9).unwrap_or(0)
        );
    }
    let n = seeds.len().max(1) as f64;
    println!(
        "| mean | {:.0} % | {:.0} % | {:.0} % | {:.0} % | |",
        sums[0] / n,
        sums[1] / n,
        sums[2] / n,
        sums[3] / n
    );
    Ok(())
}
