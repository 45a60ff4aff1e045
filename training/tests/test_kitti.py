from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from bevtrack_train.geometry import Box, wrap_angle
from bevtrack_train.kitti import (
    Calib,
    Dataset,
    KittiError,
    LabelRow,
    read_label_file,
    read_velodyne,
)
from bevtrack_train.synthetic import box_to_label_line, default_calib, write_calib


def test_tracklets_group_by_scene_and_track_sorted(tiny_root: Path):
    ds = Dataset(tiny_root)
    assert ds.scenes == [0, 1, 17]
    ts = ds.tracklets([0, 1], "Car")
    assert [(t.scene, t.track_id) for t in ts] == [(0, 0), (0, 1), (1, 0), (1, 1)]
    assert all([f.frame for f in t.frames] == list(range(6)) for t in ts)
    assert ds.tracklets([0], "Van") == []
    assert len(ds.tracklets([0, 1, 17], "All")) == 6


def test_label_round_trip_recovers_velodyne_box(tmp_path: Path):
    r_rect, tr = default_calib()
    write_calib(tmp_path / "calib.txt", r_rect, tr, detection_style=True)
    calib = Calib.read(tmp_path / "calib.txt")
    b = Box(12.5, -3.25, -0.8, 4.1, 1.7, 1.45, 0.7)
    (tmp_path / "l.txt").write_text(box_to_label_line(3, 7, "Car", b, r_rect, tr) + "\n")
    row = read_label_file(tmp_path / "l.txt")[0]
    back = calib.label_to_box(row, apply_rect=True)
    assert np.allclose(back.center(), b.center(), atol=2e-6)
    assert abs(wrap_angle(back.yaw - b.yaw)) < 2e-6
    # Dropping R_rect moves the box (≈0.5° at 13 m), as the published loaders do.
    unrect = calib.label_to_box(row, apply_rect=False)
    assert 0.01 < math.dist(unrect.center(), b.center()) < 0.5


def test_label_to_box_formula():
    calib = Calib(np.eye(3), np.concatenate([np.eye(3), np.array([[1.0], [2.0], [3.0]])], axis=1))
    row = LabelRow(0, 1, "Car", 0, 0, 0, (0, 0, 0, 0), 2.0, 1.6, 3.9, 5.0, 6.0, 7.0, 0.25)
    b = calib.label_to_box(row, True)
    assert b.center() == pytest.approx((4.0, 3.0, 4.0))
    assert b.yaw == pytest.approx(-0.25 - math.pi / 2)


def test_both_calib_spellings_read_the_same(tmp_path: Path):
    r_rect, tr = default_calib()
    write_calib(tmp_path / "a.txt", r_rect, tr, detection_style=False)
    write_calib(tmp_path / "b.txt", r_rect, tr, detection_style=True)
    a, b = Calib.read(tmp_path / "a.txt"), Calib.read(tmp_path / "b.txt")
    assert np.array_equal(a.r_rect, b.r_rect) and np.array_equal(a.tr_velo_cam, b.tr_velo_cam)


def test_bad_rows_name_file_and_line(tmp_path: Path):
    p = tmp_path / "0000.txt"
    p.write_text("0 1 Car 0 0 0 1 2 3 4 1.5 1.6 3.9 1 2 3\n")
    with pytest.raises(KittiError, match=r"0000\.txt:1: expected 17 columns"):
        read_label_file(p)
    p.write_text("0 1 Car 0 0 0 1 2 3 4 1.5 1.6 3.9 1 2 x 0.1\n")
    with pytest.raises(KittiError, match=r"0000\.txt:1: column 16 \(z\)"):
        read_label_file(p)
    p.write_text("0 1 Boat 0 0 0 1 2 3 4 1.5 1.6 3.9 1 2 3 0.1\n")
    with pytest.raises(KittiError, match="unknown object class 'Boat'"):
        read_label_file(p)


def test_missing_calib_key_is_named(tmp_path: Path):
    p = tmp_path / "c.txt"
    p.write_text("P2: " + " ".join(["1"] * 12) + "\nR_rect " + " ".join(["1"] * 9) + "\n")
    with pytest.raises(KittiError, match="missing calibration key Tr_velo_cam"):
        Calib.read(p)


def test_velodyne_reader_and_missing_frame(tmp_path: Path, tiny_root: Path):
    pts = np.arange(20, dtype="<f4").reshape(5, 4)
    pts.tofile(tmp_path / "x.bin")
    assert np.array_equal(read_velodyne(tmp_path / "x.bin"), pts)
    np.arange(5, dtype="<f4").tofile(tmp_path / "bad.bin")
    with pytest.raises(KittiError, match="multiple of 16"):
        read_velodyne(tmp_path / "bad.bin")
    assert Dataset(tiny_root).load_points(0, 999).shape == (1, 4)
