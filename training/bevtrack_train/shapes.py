"""3D candidate shapes: crop a box (enlarged by [tracker] crop_scale) and canonicalise, then
resample to a fixed count by random drop / duplicate (SC3D)."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from .bev import to_canonical
from .geometry import Box

F32 = npt.NDArray[np.float32]


def crop_canonical(points: npt.NDArray[np.floating], box: Box, scale: float) -> F32:
    """Points inside `box` × scale, as float32 in its canonical frame (order kept)."""
    if points.shape[0] == 0:
        return np.zeros((0, 3), dtype=np.float32)
    xyz = points[:, :3].astype(np.float32).astype(np.float64)
    inside = box.inside_mask(xyz, scale)
    return to_canonical(points[inside], box)


def resample(points: F32, n: int, rng: np.random.Generator) -> F32:
    """Exactly n points: a random subset when there are more, all of them plus random duplicates
    when fewer, zeros when empty."""
    m = points.shape[0]
    if m == 0:
        return np.zeros((n, 3), dtype=np.float32)
    if m >= n:
        idx = rng.choice(m, n, replace=False)
    else:
        idx = np.concatenate([np.arange(m), rng.choice(m, n - m, replace=True)])
    return np.ascontiguousarray(points[idx, :3], dtype=np.float32)


def similarity_target(gt: Box, cand: Box, sigma: float, yaw_scale_deg: float) -> float:
    """Eq. 2's Gaussian ρ(d) = exp(−d²/(2σ²)); d = |(dx, dy, dyaw_deg / yaw_scale)| of the
    candidate in the GT frame."""
    dx, dy, _, dyaw = gt.offset_to(cand)
    d2 = dx * dx + dy * dy + (np.degrees(dyaw) / yaw_scale_deg) ** 2
    return float(np.exp(-0.5 * d2 / (sigma * sigma)))
