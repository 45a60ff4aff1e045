from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from bevtrack_train.anchors import cosine_window, make_anchors


def test_proposal_case_ranks_and_decodes_the_peak_first(config):
    pytest.importorskip("torch")
    from bevtrack_train.export import PROPOSAL_CASE_SIZE, proposal_case

    rpn = config.rpn
    k, s = rpn.anchor_count, rpn.score_size
    rng = np.random.default_rng(5)
    cls = rng.uniform(0.0, 0.2, (k, s, s)).astype(np.float32)
    reg = rng.normal(0.0, 0.1, (2 * k, s, s)).astype(np.float32)
    # A clear peak off-centre at angle 3, row 6, column 11.
    cls[3, 6, 11] = 0.99
    case = proposal_case(cls, reg, config, 16)
    peak = 3 * s * s + 6 * s + 11
    assert case["indices"][0] == peak and len(case["indices"]) == 16
    assert len(set(case["indices"])) == 16
    a = make_anchors(rpn, config.bev)
    length, width = PROPOSAL_CASE_SIZE
    x, y, yaw = case["proposals"][0]
    assert math.isclose(x, a.x[peak] + float(reg[6, 6, 11]) * length, rel_tol=1e-12)
    assert math.isclose(y, a.y[peak] + float(reg[7, 6, 11]) * width, rel_tol=1e-12)
    assert math.isclose(yaw, math.radians(-5 + 10 * 3 / 4), rel_tol=1e-12)
    # Ranked by the windowed score, best first.
    w = rpn.window_influence
    score = (1 - w) * cls.astype(np.float64).ravel() + w * cosine_window(rpn)
    ranked = score[case["indices"]]
    assert np.all(np.diff(ranked) <= 0) and ranked[-1] >= np.sort(score)[-16]


def test_export_writes_the_proposal_case(tmp_path: Path, config):
    torch = pytest.importorskip("torch")
    pytest.importorskip("onnx")
    from dataclasses import replace

    from bevtrack_train.export import export
    from bevtrack_train.model import DoubleSiamese

    small = replace(config, siamese3d=replace(config.siamese3d, points=32))
    torch.manual_seed(0)
    export(DoubleSiamese(small, 0.125), small, tmp_path, {"training": None})
    case = json.loads((tmp_path / "golden" / "proposals.json").read_text())
    cls = np.load(tmp_path / case["cls_prob"])[case["batch_index"]]
    assert len(case["indices"]) == config.rpn.candidates == case["top"]
    assert all(0 <= i < cls.size for i in case["indices"])
    assert np.all(np.isfinite(np.array(case["proposals"])))
