"""Checks on the real KITTI labels and scans in ../shared (skipped when it is absent)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from bevtrack_train.bev import search_bev
from bevtrack_train.config import REPO_ROOT
from bevtrack_train.kitti import Calib, Dataset, read_label_file, read_velodyne
from bevtrack_train.shapes import crop_canonical

SHARED = REPO_ROOT.parent / "shared" / "data"
TRACKING = SHARED / "kitti-tracking-labels"
OBJECTS = SHARED / "kitti-object-samples" / "training"


def _require(p: Path) -> None:
    if not p.exists():
        pytest.skip(f"{p} absent (KITTI data live outside the repository)")


def test_car_test_split_frame_count_matches_the_protocol(config):
    _require(TRACKING)
    ds = Dataset(TRACKING)
    ts = ds.tracklets(list(config.splits.test), "Car")
    # The KITTI Car test split has 6424 frames, first frames included
    # (docs/protocol.md#kitti-frame-and-tracklet-counts).
    assert sum(len(t.frames) for t in ts) == 6424
    vans = ds.tracklets(list(config.splits.test), "Van")
    assert {t.cls for t in vans} == {"Van"}


def test_real_scan_object_lands_in_the_search_raster_centre(config, tmp_path: Path):
    _require(OBJECTS)
    calib = Calib.read(OBJECTS / "calib" / "000002.txt")
    text = (OBJECTS / "label_2" / "000002.txt").read_text().splitlines()
    # Detection rows lack frame and track id; the tracking reader takes them with a prefix.
    (tmp_path / "l.txt").write_text("".join(f"0 -1 {line}\n" for line in text))
    rows = [r for r in read_label_file(tmp_path / "l.txt") if r.cls == "Car"]
    pts = read_velodyne(OBJECTS / "velodyne" / "000002.bin")
    best = max(
        (calib.label_to_box(r, True) for r in rows),
        key=lambda b: crop_canonical(pts, b, 1.0).shape[0],
    )
    crop = crop_canonical(pts, best, 1.0)
    assert crop.shape[0] > 30
    # The geometrically right transform (R_rect applied) holds more of the car's points.
    assert len(rows) == 1
    unrect = calib.label_to_box(rows[0], False)
    assert crop.shape[0] > crop_canonical(pts, unrect, 1.0).shape[0]
    r = search_bev(pts, best, config.bev)
    cell, size = config.bev.cell_m, config.bev.search_size_px
    lo = -0.5 * size * cell
    q = crop[(crop[:, 2] >= config.bev.z_min_m) & (crop[:, 2] < config.bev.z_max_m)].astype(
        np.float64
    )
    rows = np.floor((q[:, 0] - lo) / cell).astype(int)
    cols = np.floor((q[:, 1] - lo) / cell).astype(int)
    assert q.shape[0] > 30 and r[0, rows, cols].all()
    # The object sits at the centre: its pixels are within half a box of the centre pixel.
    assert np.abs(rows - size // 2).max() <= 0.5 * best.l / cell + 1
