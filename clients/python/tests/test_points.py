"""Points in: shapes and dtypes checked, and no copy but the packed bytes."""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest
from conftest import INIT_BOX

from bevtrack_client import Box, Client, pack_points


@pytest.mark.parametrize(
    ("points", "says"),
    [
        (np.zeros((10, 3), np.float64), "dtype <f8"),
        (np.zeros((10, 4), ">f4"), "little-endian float32"),
        (np.zeros((10, 2), np.float32), "shape (10, 2)"),
        (np.zeros((10, 5), np.float32), "shape (10, 5)"),
        (np.zeros(12, np.float32), "shape (12,)"),
        (np.zeros((0, 4), np.float32), "no points"),
        (np.zeros((4, 10), np.float32).T, "not C-contiguous"),
        (np.zeros((10, 8), np.float32)[:, :4], "not C-contiguous"),
        ([[1.0, 2.0, 3.0]], "numpy array"),
    ],
)
def test_wrong_points_are_a_value_error_naming_the_problem(points, says):
    with pytest.raises(ValueError, match=None) as e:
        pack_points(points)
    assert says in str(e.value)


def test_packing_is_the_rows_as_little_endian_f32():
    p = np.arange(12, dtype=np.float32).reshape(4, 3)
    packed = pack_points(p)
    assert (packed.num_points, packed.point_dim) == (4, 3)
    assert np.array_equal(np.frombuffer(packed.data, "<f4").reshape(4, 3), p)


def test_packing_makes_no_copy_beyond_the_packed_bytes():
    points = np.zeros((500_000, 4), np.float32)  # 8 MB
    tracemalloc.start()
    try:
        packed = pack_points(points)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert len(packed.data) == points.nbytes
    # One scan-sized buffer (the bytes handed to protobuf), nothing like a second one.
    assert points.nbytes <= peak < points.nbytes + 64 * 1024


def test_a_refused_frame_is_not_sent_and_the_session_goes_on(server, frames):
    with Client(server.grpc) as client, client.session(INIT_BOX, frames[0]) as session:
        with pytest.raises(ValueError, match="dtype"):
            session.track(frames[1].astype(np.float64))
        assert session.track(frames[1]).seq == 1


def test_boxes_are_checked_before_sending(server, frames):
    with pytest.raises(ValueError, match="7 values"):
        Box.of([1, 2, 3])
    with pytest.raises(ValueError, match="finite"):
        Box.of([1, 2, 3, 4, 5, 6, float("nan")])
    with Client(server.grpc) as client, pytest.raises(ValueError, match="search 'grid'"):
        client.session(INIT_BOX, frames[0], search="grid")
