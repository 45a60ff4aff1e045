#!/usr/bin/env bash
# Every check CI runs: formatting, lints, and the whole test suite (unit, property, integration,
# real-KITTI tests that skip without ../shared, and the simulate → eval end-to-end run).
set -euo pipefail
cd "$(dirname "$0")/.."

echo "== ONNX Runtime library (PyPI wheel)"
bash scripts/fetch-ort.sh
echo "== cargo fmt --check"
cargo fmt --all -- --check
echo "== cargo clippy --all-targets -- -D warnings"
cargo clippy --all-targets -- -D warnings
echo "== cargo test"
cargo test --all-targets
cargo test --doc
