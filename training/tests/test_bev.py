from __future__ import annotations

import math

import numpy as np

from bevtrack_train.bev import model_bev, rasterise, search_bev, to_canonical
from bevtrack_train.geometry import Box


def test_point_lands_in_the_expected_pixel(config):
    b = config.bev
    cell = b.cell_m
    s = b.search_size_px
    # Canonical (x, y) inside pixel (row 100, col 70): lo + (r + 0.5)·cell.
    lo = -0.5 * s * cell
    p = np.array([[lo + 100.5 * cell, lo + 70.5 * cell, 0.5]], dtype=np.float32)
    r = rasterise(p, s, b)
    assert r.shape == (3, s, s)
    assert np.argwhere(r[0]).tolist() == [[100, 70]]
    assert r[1, 100, 70] == np.float32((0.5 - b.z_min_m) / (b.z_max_m - b.z_min_m))
    assert r[2, 100, 70] == np.float32(math.log(2) / math.log(b.density_log_norm))
    assert np.count_nonzero(r) == 3


def test_origin_is_the_centre_pixel_and_axes(config):
    b = config.bev
    s = b.model_size_px
    r = rasterise(
        np.array([[0.0, 0.0, 0.0], [0.2, 0.0, 0.0], [0.0, 0.2, 0.0]], dtype=np.float32), s, b
    )
    c = s // 2
    k = int(round(0.2 / b.cell_m))
    assert {tuple(x) for x in np.argwhere(r[0]).tolist()} == {(c, c), (c + k, c), (c, c + k)}


def test_channels_max_height_density_and_vertical_extent(config):
    b = config.bev
    z = [b.z_min_m, -0.2, 0.7, b.z_max_m, b.z_min_m - 0.01]
    pts = np.array([[0.01, 0.01, v] for v in z], dtype=np.float32)
    r = rasterise(pts, b.model_size_px, b)
    c = b.model_size_px // 2
    # z_max is exclusive and below z_min is dropped: 3 points count.
    assert r[0, c, c] == 1.0
    assert r[1, c, c] == np.float32((0.7 - b.z_min_m) / (b.z_max_m - b.z_min_m))
    assert r[2, c, c] == np.float32(min(1.0, math.log(4) / math.log(b.density_log_norm)))
    many = np.repeat(pts[1:2], 1000, axis=0)
    assert rasterise(many, b.model_size_px, b)[2, c, c] == 1.0


def test_empty_and_out_of_range_input_give_zeros(config):
    b = config.bev
    assert not rasterise(np.zeros((0, 3), dtype=np.float32), b.search_size_px, b).any()
    far = np.array([[100.0, 0.0, 0.0], [0.0, -5.1, 0.0]], dtype=np.float32)
    assert not rasterise(far, b.search_size_px, b).any()


def test_order_independent_and_search_uses_reference_frame(config):
    rng = np.random.default_rng(1)
    box = Box(10.0, -3.0, -0.5, 3.9, 1.6, 1.5, 0.9)
    pts = np.concatenate(
        [box.to_world(rng.uniform(-4, 4, (500, 3))), rng.uniform(0, 1, (500, 1))], axis=1
    ).astype(np.float32)
    a = search_bev(pts, box, config.bev)
    b = search_bev(pts[::-1].copy(), box, config.bev)
    assert np.array_equal(a, b)
    # A point on the reference box's heading, 1.1 m ahead, lands 1.1 m along the rows.
    ahead = box.to_world(np.array([[1.1, 0.0, 0.0]])).astype(np.float32)
    r = search_bev(ahead, box, config.bev)
    row, col = np.argwhere(r[0])[0]
    c = config.bev.search_size_px // 2
    assert col == c and row == int(
        math.floor(1.1 / config.bev.cell_m + 0.5 * config.bev.search_size_px)
    )
    assert np.allclose(to_canonical(ahead, box), [[1.1, 0.0, 0.0]], atol=1e-5)


def test_model_raster_size(config):
    m = config.bev.model_size_px
    assert model_bev(np.zeros((1, 3), dtype=np.float32), config.bev).shape == (3, m, m)
