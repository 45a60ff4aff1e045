"""A KITTI-layout directory (made by `bevtrack simulate`) through the client, against the
local evaluator `bevtrack eval` on the same data: the same ground truth, the same tracked boxes.
"""

from __future__ import annotations

import json
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO, TRACKER_FLAGS, bevtrack_bin

from bevtrack_client import Box, Client
from bevtrack_client.kitti import load_scan, load_tracklet

MASK = (1 << 64) - 1


def splitmix64(x: int) -> int:
    z = (x + 0x9E3779B97F4A7C15) & MASK
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & MASK
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & MASK
    return z ^ (z >> 31)


def tracklet_seed(seed: int, scene: int, track_id: int) -> int:
    """The evaluator's per-tracklet seed (src/eval/runner.rs), so sessions sample as it does."""
    for v in (scene, track_id & MASK):
        seed = splitmix64(seed ^ splitmix64(v))
    return seed


@pytest.fixture(scope="module")
def sim(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("sim")
    cmd = [bevtrack_bin(), "simulate", "--out", root, "--sequences", "1", "--frames", "12"]
    subprocess.run(cmd, check=True, capture_output=True)
    return root


@pytest.fixture(scope="module")
def evaluated(sim: Path, tmp_path_factory: pytest.TempPathFactory) -> dict:
    """`bevtrack eval`'s frame records of every Car tracklet, by (scene, track id)."""
    out = tmp_path_factory.mktemp("eval")
    cmd = [bevtrack_bin(), "eval", "--data", sim, "--split", "all", "--class", "Car", "--out"]
    subprocess.run([*cmd, out, *TRACKER_FLAGS, "--aggregation", "all"], check=True)
    records = defaultdict(list)
    for line in (out / "frames.jsonl").read_text().splitlines():
        r = json.loads(line)
        records[(r["scene"], r["track_id"])].append(r)
    assert records, "the simulated scene has no Car tracklet"
    return {key: sorted(rs, key=lambda r: r["frame"]) for key, rs in records.items()}


def test_tracklet_boxes_equal_the_evaluators_ground_truth(sim, evaluated):
    for (scene, track_id), records in evaluated.items():
        t = load_tracklet(sim, scene, track_id)
        assert t.object_class == "Car" and list(t.frames) == [r["frame"] for r in records]
        got = np.array([b.as_tuple() for b in t.boxes])
        assert np.allclose(got, [r["gt"] for r in records], rtol=0, atol=1e-9)


def test_tracked_boxes_equal_the_local_evaluators(server, sim, evaluated):
    with Client(server.grpc) as client:
        for (scene, track_id), records in evaluated.items():
            first = records[0]
            seed = tracklet_seed(0, scene, track_id)
            scan = load_scan(sim, scene, first["frame"])
            with client.session(Box.of(first["gt"]), scan, "Car", seed=seed) as s:
                for r in records[1:]:
                    got = s.track(load_scan(sim, scene, r["frame"]))
                    assert list(got.box.as_tuple()) == r["pred"], (scene, track_id, r["frame"])
                    assert np.float32(got.score) == np.float32(r["score"])


def test_the_example_tracks_a_tracklet(server, sim, evaluated):
    (scene, track_id), records = max(evaluated.items(), key=lambda kv: len(kv[1]))
    example = REPO / "clients" / "python" / "examples" / "track_kitti.py"
    cmd = [sys.executable, example, sim, str(scene), str(track_id), "--server", server.grpc]
    lines = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout.splitlines()
    assert [int(line.split()[1]) for line in lines] == [r["frame"] for r in records[1:]]
    assert all("off GT" in line for line in lines)
