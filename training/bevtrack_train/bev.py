"""Bird-eye-view rasterisation, specified to be mirrored bit-for-bit by the Rust server.

Input: canonical-frame points, float32 (N, ≥3). A frame's points reach the canonical frame of
the reference box through `to_canonical`: each float32 coordinate is promoted to float64,
transformed exactly as `Box3::to_local` ([c·dx + s·dy, −s·dx + c·dy, dz] with d = p − centre,
s, c = sin, cos of the yaw from the C library), then rounded to float32 (as
`PointCloud::to_local`). The model point cloud is stored canonical already.

Grid (all arithmetic float64 on the float32 coordinates promoted):
- cell = search_extent_m / search_size_px, the same for the search and the model raster;
- a raster of S pixels spans [lo, −lo) with lo = ((−0.5) · S) · cell (evaluated in that order)
  on both axes; span = z_max_m − z_min_m; axis 0 (rows) is the
  canonical x (forward, along the heading), axis 1 (columns) the canonical y (left);
- row = floor((x − lo) / cell), col = floor((y − lo) / cell); pixel (r, c) covers
  [lo + r·cell, lo + (r+1)·cell) and its centre is lo + (r + ½)·cell; with S odd the origin is
  the centre of pixel (S // 2, S // 2);
- a point counts when 0 ≤ row < S, 0 ≤ col < S and z_min_m ≤ z < z_max_m (z relative to the
  reference centre, i.e. the canonical z).

Channels, (C, S, S) float32 with C = N + 2:
- 0 … N−1: occupancy of vertical slice k = min(N − 1, floor((z − z_min) / ((z_max − z_min) / N))):
  1.0 if any point of the pixel falls in the slice, else 0.0;
- N: maximum height, max over the pixel's points of (z − z_min) / (z_max − z_min) in float64,
  rounded to float32 once; 0.0 for an empty pixel;
- N + 1: density, min(1, ln(1 + n) / ln(density_log_norm)) in float64 for the pixel's n points,
  rounded to float32; 0.0 for an empty pixel.
Every channel is an order-independent reduction (any / max / count), so no point "wins" and the
raster does not depend on the order of the input points. Empty input gives an all-zero raster.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from .config import BevConfig
from .geometry import Box

F32 = npt.NDArray[np.float32]


def to_canonical(points: npt.NDArray[np.floating], box: Box) -> F32:
    """(N, ≥3) velodyne points → (N, 3) float32 points in `box`'s canonical frame."""
    if points.shape[0] == 0:
        return np.zeros((0, 3), dtype=np.float32)
    xyz = points[:, :3].astype(np.float32).astype(np.float64)
    return box.to_local(xyz).astype(np.float32)


def rasterise(canonical: npt.NDArray[np.float32], size_px: int, cfg: BevConfig) -> F32:
    """The (C, size_px, size_px) raster of canonical float32 points (see module docstring)."""
    n_slices = cfg.vertical_slices
    out = np.zeros((n_slices + 2, size_px, size_px), dtype=np.float32)
    if canonical.shape[0] == 0:
        return out
    q = np.asarray(canonical[:, :3], dtype=np.float32).astype(np.float64)
    cell = cfg.search_extent_m / cfg.search_size_px
    lo = -0.5 * size_px * cell
    row = np.floor((q[:, 0] - lo) / cell)
    col = np.floor((q[:, 1] - lo) / cell)
    z = q[:, 2]
    keep = (
        (row >= 0)
        & (row < size_px)
        & (col >= 0)
        & (col < size_px)
        & (z >= cfg.z_min_m)
        & (z < cfg.z_max_m)
    )
    if not keep.any():
        return out
    row = row[keep].astype(np.int64)
    col = col[keep].astype(np.int64)
    z = z[keep]
    flat = row * size_px + col
    span = cfg.z_max_m - cfg.z_min_m
    sl = np.minimum(n_slices - 1, np.floor((z - cfg.z_min_m) / (span / n_slices)).astype(np.int64))
    occ = np.zeros(n_slices * size_px * size_px, dtype=bool)
    occ[sl * size_px * size_px + flat] = True
    out[:n_slices] = occ.reshape(n_slices, size_px, size_px).astype(np.float32)
    height = np.zeros(size_px * size_px, dtype=np.float64)
    np.maximum.at(height, flat, (z - cfg.z_min_m) / span)
    out[n_slices] = height.reshape(size_px, size_px).astype(np.float32)
    counts = np.bincount(flat, minlength=size_px * size_px).astype(np.float64)
    density = np.minimum(1.0, np.log1p(counts) / math.log(cfg.density_log_norm))
    out[n_slices + 1] = density.reshape(size_px, size_px).astype(np.float32)
    return out


def search_bev(frame_points: npt.NDArray[np.floating], reference: Box, cfg: BevConfig) -> F32:
    """The search raster: the frame around the reference (previous) box, in its canonical frame."""
    return rasterise(to_canonical(frame_points, reference), cfg.search_size_px, cfg)


def model_bev(model_canonical: npt.NDArray[np.float32], cfg: BevConfig) -> F32:
    """The model raster of the (canonical) model point cloud."""
    return rasterise(model_canonical, cfg.model_size_px, cfg)
