#!/usr/bin/env bash
# The main job on the embedded default: simulate a small KITTI-format data set, start the tracking
# service on loopback with the bundled learned models (models/: BEV Siamese RPN top-16 + 3D
# Siamese PointNet through ONNX Runtime), stream every test-split scene through it once with the
# fleet-evaluation client (one multi-target session per scene, every tracklet a target), and
# print the Success/Precision table. No external services.
set -euo pipefail
cd "$(dirname "$0")/.."

out=${BEVTRACK_DEMO_OUT:-out/demo}
grpc_port=${BEVTRACK_DEMO_GRPC_PORT:-50151}
http_port=${BEVTRACK_DEMO_HTTP_PORT:-8180}
bash scripts/fetch-ort.sh
cargo build --release --quiet
bin=target/release/bevtrack

"$bin" simulate --preset tiny --out "$out/data"
"$bin" simulate --stats "$out/data"

"$bin" serve --grpc-addr "127.0.0.1:$grpc_port" --http-addr "127.0.0.1:$http_port" &
server=$!
trap 'kill "$server" 2>/dev/null || true; wait "$server" 2>/dev/null || true' EXIT
for _ in $(seq 1 100); do
    if python3 -c "import urllib.request,sys; urllib.request.urlopen('http://127.0.0.1:$http_port/readyz', timeout=1)" 2>/dev/null; then
        break
    fi
    sleep 0.2
done

"$bin" eval --server "http://127.0.0.1:$grpc_port" --group-by-scene --data "$out/data" --split test \
    --class All --search rpn --candidates 16 --scorer siamese --best-proposal --out "$out/eval-learned"
cat "$out/eval-learned/summary.md"
