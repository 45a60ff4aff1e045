from __future__ import annotations

import math

import numpy as np

from bevtrack_train.anchors import (
    anchor_ious,
    cosine_window,
    decode,
    make_anchors,
    rank_proposals,
    sample_anchors,
    top_proposals,
)


def test_anchor_layout(config):
    a = make_anchors(config.rpn, config.bev)
    s, k = config.rpn.score_size, config.rpn.anchor_count
    assert len(a) == k * s * s == 1445
    step = config.rpn.stride_px * config.bev.cell_m
    centre = (s // 2) * s + s // 2
    assert a.x[centre] == 0 and a.y[centre] == 0
    assert math.isclose(a.x[centre + s], step) and math.isclose(a.y[centre + 1], step)
    assert np.allclose(np.degrees(np.unique(a.yaw)), np.linspace(-5, 5, 5))


def test_sampling_counts_and_pools(config):
    rpn = config.rpn
    a = make_anchors(rpn, config.bev)
    gt = (0.3, -0.2, math.radians(2))
    iou = anchor_ious(a, gt, 3.9, 1.6)
    s = sample_anchors(iou, a, gt, 3.9, 1.6, rpn, np.random.default_rng(0))
    assert (
        s.index.shape == (rpn.samples_per_frame,)
        and len(set(s.index.tolist())) == rpn.samples_per_frame
    )
    assert s.positive.sum() == rpn.positives
    assert ((s.iou > 0) & (s.iou <= rpn.positive_iou)).sum() == rpn.partials
    assert (s.iou == 0).sum() == rpn.samples_per_frame - rpn.positives - rpn.partials
    # Targets decode back to the GT.
    p = s.index[s.positive][0]
    assert math.isclose(a.x[p] + s.reg_target[s.positive][0, 0] * 3.9, gt[0], abs_tol=1e-6)
    assert math.isclose(a.y[p] + s.reg_target[s.positive][0, 1] * 1.6, gt[1], abs_tol=1e-6)


def test_sampling_without_positives_fills_with_negatives(config):
    rpn = config.rpn
    a = make_anchors(rpn, config.bev)
    gt = (9.0, 9.0, 0.0)  # outside the anchor grid
    s = sample_anchors(anchor_ious(a, gt, 3.9, 1.6), a, gt, 3.9, 1.6, rpn, np.random.default_rng(0))
    assert s.index.shape == (rpn.samples_per_frame,) and s.positive.sum() == 0


def test_decode_and_window_ranking(config):
    rpn = config.rpn
    a = make_anchors(rpn, config.bev)
    reg = np.zeros((2 * rpn.anchor_count, rpn.score_size, rpn.score_size), dtype=np.float32)
    reg[0, 8, 8] = 0.5
    d = decode(a, reg, 4.0, 2.0)
    assert math.isclose(d[8 * 17 + 8, 0], 2.0) and d[8 * 17 + 8, 1] == 0
    w = cosine_window(rpn)
    assert w.argmax() == 8 * 17 + 8
    flat = np.full((rpn.anchor_count, rpn.score_size, rpn.score_size), 0.5)
    assert rank_proposals(flat, rpn)[0] % (17 * 17) == 8 * 17 + 8


def test_nms_keeps_proposals_apart_and_reaches_the_count(config):
    from dataclasses import replace

    rpn = replace(config.rpn, window_influence=0.0)
    k, s = rpn.anchor_count, rpn.score_size
    cls = np.full((k, s, s), 0.1, dtype=np.float32)
    cls[:, s // 2, s // 2] = 0.9 - 0.01 * np.arange(k)
    cls[0, 2, 2] = 0.5
    reg = np.zeros((2 * k, s, s), dtype=np.float32)
    a = make_anchors(rpn, config.bev)
    centre, far = (s // 2) * s + s // 2, 2 * s + 2
    plain, _ = top_proposals(cls, reg, a, replace(rpn, nms_radius_m=0.0), 4.0, 1.6, 5)
    assert all(i % (s * s) == centre for i in plain)
    idx, props = top_proposals(cls, reg, a, replace(rpn, nms_radius_m=1.0), 4.0, 1.6, 16)
    assert len(idx) == 16 and (idx[0], idx[1]) == (centre, far)
    d = np.hypot(props[:, None, 0] - props[None, :, 0], props[:, None, 1] - props[None, :, 1])
    assert d[~np.eye(16, dtype=bool)].min() > 1.0
