"""Per-operator time of the three exported graphs under ONNX Runtime's profiler, at the batch
sizes the tracker runs them with (one search raster, one model raster, the top-C candidates
plus the model through the PointNet).

    python -m bevtrack_train.profile --models ../models [--threads 2] [--runs 50]

Prints, per graph, the median and fastest wall time of one run and the share of kernel time
each operator type takes (with its node count), as a Markdown table (docs/performance.md).
"""

from __future__ import annotations

import argparse
import collections
import json
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from .config import load_config

# The PointNet batch of one tracking step: C = 16 candidates and the model shape.
POINTNET_BATCH = 17


def graph_inputs(models: Path, points: int) -> dict[str, dict[str, np.ndarray]]:
    """Random inputs of the shapes each graph declares, batch as the tracker runs them."""
    man = json.loads((models / "manifest.json").read_text())
    rng = np.random.default_rng(0)
    feeds: dict[str, dict[str, np.ndarray]] = {}
    for name, g in man["graphs"].items():
        batch = POINTNET_BATCH if name == "pointnet" else 1
        feed = {}
        for i in g["inputs"]:
            shape = [
                batch if k == 0 else (points if d < 0 else d) for k, d in enumerate(i["shape"])
            ]
            feed[i["name"]] = rng.random(shape, dtype=np.float32)
        feeds[g["file"]] = feed
    return feeds


def profile_graph(
    path: Path, feed: dict[str, np.ndarray], threads: int, runs: int
) -> dict[str, Any]:
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    # As the Rust runtime runs them: no spinning pool threads, no CPU arena (src/infer/model.rs).
    so.add_session_config_entry("session.intra_op.allow_spinning", "0")
    so.enable_cpu_mem_arena = False
    with tempfile.TemporaryDirectory() as tmp:
        so.enable_profiling = True
        so.profile_file_prefix = str(Path(tmp) / "profile")
        sess = ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])
        for _ in range(5):
            sess.run(None, feed)
        wall = []
        for _ in range(runs):
            t = time.perf_counter()
            sess.run(None, feed)
            wall.append((time.perf_counter() - t) * 1e3)
        events = json.loads(Path(sess.end_profiling()).read_text())
    by_op: collections.Counter[str] = collections.Counter()
    nodes: dict[str, set[str]] = collections.defaultdict(set)
    for e in events:
        if e.get("cat") == "Node" and e["name"].endswith("_kernel_time"):
            op = e["args"]["op_name"]
            by_op[op] += e["dur"]
            nodes[op].add(e["name"])
    total = sum(by_op.values()) or 1
    return {
        "p50_ms": statistics.median(wall),
        "min_ms": min(wall),
        "ops": [(op, 100.0 * us / total, len(nodes[op])) for op, us in by_op.most_common()],
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--models", type=Path, required=True)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--runs", type=int, default=50)
    ap.add_argument("--top", type=int, default=8, help="operator types listed per graph")
    a = ap.parse_args(argv)
    points = load_config().siamese3d.points
    for file, feed in graph_inputs(a.models, points).items():
        r = profile_graph(a.models / file, feed, a.threads, a.runs)
        shapes = ", ".join(f"{k} {list(v.shape)}" for k, v in feed.items())
        print(
            f"\n{file} ({shapes}): p50 {r['p50_ms']:.2f} ms, "
            f"fastest {r['min_ms']:.2f} ms, {a.threads} threads\n"
        )
        print("| operator | share of kernel time | nodes |\n|---|---:|---:|")
        for op, share, n in r["ops"][: a.top]:
            print(f"| {op} | {share:.1f} % | {n} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
