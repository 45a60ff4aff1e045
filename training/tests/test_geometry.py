from __future__ import annotations

import math

import numpy as np

from bevtrack_train.geometry import Box, bev_iou_many, rect_corners


def _clip_area(subject: list[tuple[float, float]], clip: list[tuple[float, float]]) -> float:
    """Sutherland–Hodgman reference for the vectorised intersection."""
    out = subject
    for i in range(len(clip)):
        a, b = clip[i], clip[(i + 1) % len(clip)]
        inp, out = out, []

        def side(p, a=a, b=b):
            return (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0])

        for j in range(len(inp)):
            p, q = inp[j], inp[(j + 1) % len(inp)]
            sp, sq = side(p), side(q)
            if sp >= 0:
                out.append(p)
            if (sp >= 0) != (sq >= 0):
                t = sp / (sp - sq)
                out.append((p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1])))
        if not out:
            return 0.0
    return 0.5 * abs(
        sum(
            out[k][0] * out[(k + 1) % len(out)][1] - out[(k + 1) % len(out)][0] * out[k][1]
            for k in range(len(out))
        )
    )


def test_vectorised_iou_matches_polygon_clipping():
    rng = np.random.default_rng(0)
    n = 300
    cx, cy, yaw = rng.uniform(-3, 3, n), rng.uniform(-2, 2, n), rng.uniform(-0.5, 0.5, n)
    gt = (0.4, -0.2, 0.1)
    iou = bev_iou_many(cx, cy, yaw, 3.9, 1.6, gt)
    a = rect_corners(cx, cy, 3.9, 1.6, yaw)
    g = rect_corners(np.array([gt[0]]), np.array([gt[1]]), 3.9, 1.6, np.array([gt[2]]))[0]
    for i in range(n):
        inter = _clip_area([tuple(p) for p in a[i]], [tuple(p) for p in g])
        assert math.isclose(iou[i], inter / (2 * 3.9 * 1.6 - inter), abs_tol=1e-9), i
    assert (iou > 0).sum() > 50 and (iou == 0).sum() > 10


def test_identical_box_iou_is_one_and_far_is_zero():
    iou = bev_iou_many(
        np.array([1.0, 9.0]), np.array([2.0, 0.0]), np.array([0.3, 0.3]), 2.0, 1.0, (1.0, 2.0, 0.3)
    )
    assert math.isclose(iou[0], 1.0, abs_tol=1e-9) and iou[1] == 0.0


def test_local_world_and_offsets_round_trip():
    b = Box(3.0, -2.0, 0.5, 4.0, 2.0, 1.5, 2.5)
    p = np.array([[1.0, 2.0, 3.0], [-4.0, 0.5, -1.0]])
    assert np.allclose(b.to_world(b.to_local(p)), p)
    moved = b.offset(1.0, -0.5, 0.2, 0.3)
    assert np.allclose(b.offset_to(moved), (1.0, -0.5, 0.2, 0.3))
    ahead = b.offset(1.0, 0.0, 0.0, 0.0)
    assert np.allclose([ahead.x - b.x, ahead.y - b.y], [math.cos(2.5), math.sin(2.5)])
