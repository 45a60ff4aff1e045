#!/usr/bin/env bash
# Every check CI runs: formatting, lints, and the whole test suite — Rust unit, property and
# integration tests (real ONNX Runtime, real gRPC/HTTP servers on port 0, the simulate → eval
# main job, real-KITTI tests that skip when the KITTI files are absent, the live page in headless
# Chromium, sessions failing over between two servers through a real redis-server and nginx —
# these three installed here when missing), the Python training package's tests (numpy-only here:
# the torch tests skip unless torch is installed in .venv) and the Python client's
# (clients/python, installed into .venv with its stubs generated from proto/, tested against real
# `bevtrack serve` processes).
set -euo pipefail
cd "$(dirname "$0")/.."
# One build from scratch: incremental caches would only add ~1 GB to target/.
export CARGO_INCREMENTAL="${CARGO_INCREMENTAL:-0}"

echo "== ONNX Runtime library (PyPI wheel)"
bash scripts/fetch-ort.sh
echo "== Python environment (.venv: numpy, tqdm, pytest, ruff)"
bash scripts/python-env.sh
echo "== Chromium, redis-server, nginx (the live page's browser test; the failover tests' store and load balancer)"
missing=()
command -v "${BEVTRACK_CHROMIUM:-chromium}" >/dev/null 2>&1 || missing+=(chromium)
command -v redis-server >/dev/null 2>&1 || missing+=(redis-server)
command -v nginx >/dev/null 2>&1 || [ -x /usr/sbin/nginx ] || missing+=(nginx)
if [ "${#missing[@]}" -gt 0 ]; then
    sudo_=()
    [ "$(id -u)" = 0 ] || sudo_=(sudo)
    "${sudo_[@]}" apt-get update -qq
    "${sudo_[@]}" env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}"
fi
echo "== cargo fmt --check"
cargo fmt --all -- --check
echo "== cargo clippy --all-targets -- -D warnings"
cargo clippy --all-targets -- -D warnings
echo "== cargo test"
cargo test --all-targets
cargo test --doc
echo "== ruff + pytest (training/); ruff (scripts/)"
.venv/bin/ruff check training
.venv/bin/ruff format --check training
.venv/bin/ruff check --line-length 100 scripts
.venv/bin/ruff format --check --line-length 100 scripts
(cd training && ../.venv/bin/python -m pytest -q)
echo "== Python client (clients/python): pip install (stubs from proto/), ruff, pytest vs bevtrack serve"
.venv/bin/python -m pip install --quiet --disable-pip-version-check ./clients/python
.venv/bin/ruff check clients/python
.venv/bin/ruff format --check clients/python
cargo build --bin bevtrack
bevtrack_bin="$(cd "${CARGO_TARGET_DIR:-target}" && pwd)/debug/bevtrack"
(cd clients/python && BEVTRACK_BIN="$bevtrack_bin" ../../.venv/bin/python -m pytest -q)
