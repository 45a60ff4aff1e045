//! `bevtrack bench …`: throughput figures printed to stdout (never asserted by tests — speed
//! targets are read off these numbers).

use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::config::Config;
use crate::geometry::{Box3, iou3d};

#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(subcommand)]
    pub what: Bench,
}

#[derive(Debug, clap::Subcommand)]
pub enum Bench {
    /// 3D IoU evaluations per second on overlapping oriented box pairs.
    Iou {
        #[arg(long, default_value_t = 1_000_000)]
        pairs: usize,
    },
}

pub fn run(args: Args, _config: &Config) -> anyhow::Result<()> {
    match args.what {
        Bench::Iou { pairs } => bench_iou(pairs),
    }
}

fn bench_iou(pairs: usize) -> anyhow::Result<()> {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let boxes: Vec<(Box3, Box3)> = (0..pairs.clamp(1, 1 << 20))
        .map(|_| {
            let a = Box3::new(
                [
                    rng.random_range(-40.0..40.0),
                    rng.random_range(-40.0..40.0),
                    -1.0,
                ],
                [3.9, 1.6, 1.5],
                rng.random_range(-3.1..3.1),
            );
            let b = a.offset(
                rng.random_range(-2.0..2.0),
                rng.random_range(-2.0..2.0),
                rng.random_range(-0.3..0.3),
                rng.random_range(-0.3..0.3),
            );
            (a, b)
        })
        .collect();
    let start = Instant::now();
    let mut sum = 0.0;
    for i in 0..pairs {
        let (a, b) = &boxes[i % boxes.len()];
        sum += iou3d(a, b);
    }
    let secs = start.elapsed().as_secs_f64();
    println!(
        "iou3d: {pairs} evaluations in {secs:.3} s = {:.2} M/s (mean IoU {:.3})",
        pairs as f64 / secs / 1e6,
        sum / pairs as f64
    );
    Ok(())
}
