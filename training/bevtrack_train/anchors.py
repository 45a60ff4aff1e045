"""RPN anchors over the search raster, their labels, sampling (paper Eq. 1) and decoding.

Anchors live in the reference box's canonical frame. Anchor index a = k·S² + i·S + j (K angles,
S = score_size): angle k, score-map row i (canonical x), column j (canonical y), matching the
network outputs cls (B, K, S, S) and reg (B, 2K, S, S) with reg channel 2k + 0 = δ_fwd and
2k + 1 = δ_lat. Centre of anchor (i, j): ((i − S//2)·stride·cell, (j − S//2)·stride·cell) m.
Regression (paper: δx = (x − xa)/w lateral, δz = (z − za)/l forward, camera axes):
δ_fwd = (x_gt − x_a)/l, δ_lat = (y_gt − y_a)/w in the canonical velodyne frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from .config import BevConfig, RpnConfig
from .geometry import bev_iou_many

F64 = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Anchors:
    x: F64  # (A,) canonical x of the centres
    y: F64
    yaw: F64

    def __len__(self) -> int:
        return int(self.x.shape[0])


def make_anchors(rpn: RpnConfig, bev: BevConfig) -> Anchors:
    s = rpn.score_size
    step = rpn.stride_px * bev.cell_m
    offs = (np.arange(s) - s // 2) * step
    yaws = np.array(rpn.anchor_yaws_rad())
    k_idx, i_idx, j_idx = np.meshgrid(
        np.arange(len(yaws)), np.arange(s), np.arange(s), indexing="ij"
    )
    return Anchors(offs[i_idx.ravel()], offs[j_idx.ravel()], yaws[k_idx.ravel()])


def anchor_ious(
    anchors: Anchors, gt_local: tuple[float, float, float], length: float, width: float
) -> F64:
    """BEV IoU of every anchor (sized like the tracked box) with the GT (x, y, yaw), same frame."""
    return bev_iou_many(anchors.x, anchors.y, anchors.yaw, length, width, gt_local)


@dataclass(frozen=True)
class AnchorSample:
    index: npt.NDArray[np.int64]  # (samples_per_frame,)
    label: npt.NDArray[np.float32]  # 1 positive, 0 otherwise
    positive: npt.NDArray[np.bool_]
    reg_target: npt.NDArray[np.float32]  # (samples_per_frame, 2): δ_fwd, δ_lat
    iou: npt.NDArray[np.float64]


def sample_anchors(
    ious: F64,
    anchors: Anchors,
    gt_local: tuple[float, float, float],
    length: float,
    width: float,
    rpn: RpnConfig,
    rng: np.random.Generator,
) -> AnchorSample:
    """Up to `positives` anchors with IoU in ]pos_iou, 1], `partials` with IoU in ]0, pos_iou] and
    the rest with IoU 0; a short pool is filled from the non-overlapping one (then any)."""
    pos = np.flatnonzero(ious > rpn.positive_iou)
    part = np.flatnonzero((ious > 0) & (ious <= rpn.positive_iou))
    zero = np.flatnonzero(ious <= 0)
    n_pos = min(rpn.positives, pos.size)
    n_part = min(rpn.partials, part.size)
    chosen = [rng.choice(pos, n_pos, replace=False), rng.choice(part, n_part, replace=False)]
    rest = rpn.samples_per_frame - n_pos - n_part
    if zero.size >= rest:
        chosen.append(rng.choice(zero, rest, replace=False))
    else:
        chosen.append(zero)
        used = np.concatenate(chosen + [np.zeros(0, dtype=np.int64)])
        left = np.setdiff1d(np.arange(len(anchors)), used)
        chosen.append(rng.choice(left, rest - zero.size, replace=False))
    index = np.concatenate(chosen).astype(np.int64)
    positive = ious[index] > rpn.positive_iou
    reg = np.stack(
        [(gt_local[0] - anchors.x[index]) / length, (gt_local[1] - anchors.y[index]) / width],
        axis=1,
    ).astype(np.float32)
    return AnchorSample(index, positive.astype(np.float32), positive, reg, ious[index])


def decode(anchors: Anchors, reg: npt.NDArray[np.floating], length: float, width: float) -> F64:
    """reg (2K, S, S) → (A, 3) canonical (x, y, yaw) proposals."""
    k = reg.shape[0] // 2
    r = np.asarray(reg, dtype=np.float64).reshape(k, 2, -1)
    d_fwd = r[:, 0, :].ravel()
    d_lat = r[:, 1, :].ravel()
    return np.stack([anchors.x + d_fwd * length, anchors.y + d_lat * width, anchors.yaw], axis=1)


def cosine_window(rpn: RpnConfig) -> F64:
    """(A,) Hanning window over the score map, repeated for every angle (SiamRPN)."""
    h = np.hanning(rpn.score_size)
    return np.tile(np.outer(h, h).ravel(), rpn.anchor_count)


def top_proposals(
    cls_prob: npt.NDArray[np.floating],
    reg: npt.NDArray[np.floating],
    anchors: Anchors,
    rpn: RpnConfig,
    length: float,
    width: float,
    count: int,
) -> tuple[npt.NDArray[np.int64], F64]:
    """The inference-time proposals: anchors by windowed score, decoded, greedily thinned so no
    kept centre lies within rpn.nms_radius_m of a better one, the first `count` → (indices (C,),
    canonical (x, y, yaw) (C, 3)). Mirrored by `ProposalRanker::top` in Rust."""
    order = rank_proposals(cls_prob, rpn)
    decoded = decode(anchors, reg, length, width)
    r2 = rpn.nms_radius_m * rpn.nms_radius_m
    kept: list[int] = []
    for a in order:
        if len(kept) == count:
            break
        if r2 > 0.0 and kept:
            dx = decoded[kept, 0] - decoded[a, 0]
            dy = decoded[kept, 1] - decoded[a, 1]
            if np.any(dx * dx + dy * dy <= r2):
                continue
        kept.append(int(a))
    index = np.array(kept, dtype=np.int64)
    return index, decoded[index]


def rank_proposals(cls_prob: npt.NDArray[np.floating], rpn: RpnConfig) -> npt.NDArray[np.int64]:
    """Anchor indices by windowed score, best first. cls_prob: (K, S, S) probabilities."""
    w = rpn.window_influence
    score = (1.0 - w) * np.asarray(cls_prob, dtype=np.float64).ravel() + w * cosine_window(rpn)
    return np.argsort(-score, kind="stable")
