#!/usr/bin/env bash
# The main job on the embedded default: simulate a small KITTI-format data set, then run the
# one-pass evaluation of the Kalman-sampler baseline (147 candidates) on its test split.
set -euo pipefail
cd "$(dirname "$0")/.."

out=${BEVTRACK_DEMO_OUT:-out/demo}
cargo build --release --quiet
bin=target/release/bevtrack
"$bin" simulate --preset tiny --out "$out/data"
"$bin" simulate --stats "$out/data"
"$bin" eval --data "$out/data" --split test --class All --search kalman --candidates 147 \
    --best-proposal --out "$out/eval-kalman"
cat "$out/eval-kalman/summary.md"
