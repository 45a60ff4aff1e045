"""Velodyne-frame geometry mirroring the Rust crate's `src/geometry` (x forward, y left, z up).

A box is (x, y, z, l, w, h, yaw): centre, length along the heading, width, height, yaw about +z.
Its canonical frame has the origin at the centre and +x along the heading. Scalar trigonometry
uses `math.sin/cos` (the C library, as Rust's `f64::sin_cos` on Linux), so both languages get
the same rotation; arithmetic is float64 in the order of `Box3::to_local`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

F64 = npt.NDArray[np.float64]
F32 = npt.NDArray[np.float32]


def wrap_angle(a: float) -> float:
    """Wraps to (-π, π], as the Rust `wrap_angle` (a truncated remainder, then one shift)."""
    r = math.fmod(a, math.tau)
    if r > math.pi:
        r -= math.tau
    elif r <= -math.pi:
        r += math.tau
    return r


@dataclass(frozen=True)
class Box:
    x: float
    y: float
    z: float
    l: float  # noqa: E741 — the protocol's name for the length
    w: float
    h: float
    yaw: float

    def center(self) -> tuple[float, float, float]:
        return (self.x, self.y, self.z)

    def to_array(self) -> list[float]:
        return [self.x, self.y, self.z, self.l, self.w, self.h, self.yaw]

    @staticmethod
    def from_array(a: list[float] | tuple[float, ...] | F64) -> Box:
        return Box(*(float(v) for v in a[:7]))

    def to_local(self, xyz: F64 | F32) -> F64:
        """(N, 3) velodyne points → (N, 3) float64 canonical-frame points."""
        s, c = math.sin(self.yaw), math.cos(self.yaw)
        p = np.asarray(xyz, dtype=np.float64)
        dx = p[:, 0] - self.x
        dy = p[:, 1] - self.y
        dz = p[:, 2] - self.z
        return np.stack([c * dx + s * dy, -s * dx + c * dy, dz], axis=1)

    def to_world(self, q: F64 | F32) -> F64:
        s, c = math.sin(self.yaw), math.cos(self.yaw)
        p = np.asarray(q, dtype=np.float64)
        return np.stack(
            [
                self.x + c * p[:, 0] - s * p[:, 1],
                self.y + s * p[:, 0] + c * p[:, 1],
                self.z + p[:, 2],
            ],
            axis=1,
        )

    def offset(self, dx: float, dy: float, dz: float, dyaw: float) -> Box:
        """Moved by (dx, dy, dz) along its own axes, then turned by dyaw (`Box3::offset`)."""
        s, c = math.sin(self.yaw), math.cos(self.yaw)
        return Box(
            self.x + c * dx - s * dy,
            self.y + s * dx + c * dy,
            self.z + dz,
            self.l,
            self.w,
            self.h,
            wrap_angle(self.yaw + dyaw),
        )

    def offset_to(self, other: Box) -> tuple[float, float, float, float]:
        """(dx, dy, dz, dyaw) of `other` in this box's frame (`Box3::offset_to`)."""
        d = self.to_local(np.array([[other.x, other.y, other.z]]))[0]
        return (float(d[0]), float(d[1]), float(d[2]), wrap_angle(other.yaw - self.yaw))

    def inside_mask(self, xyz: F64 | F32, scale: float = 1.0) -> npt.NDArray[np.bool_]:
        """Points inside the box enlarged by `scale` (`Box3::contains`, bounds inclusive)."""
        q = self.to_local(xyz)
        return (
            (np.abs(q[:, 0]) <= 0.5 * self.l * scale)
            & (np.abs(q[:, 1]) <= 0.5 * self.w * scale)
            & (np.abs(q[:, 2]) <= 0.5 * self.h * scale)
        )


def rect_corners(cx: F64, cy: F64, length: float, width: float, yaw: F64) -> F64:
    """(N, 4, 2) footprint corners, counter-clockwise from front-left (`Box3::bev_corners`)."""
    hl, hw = 0.5 * length, 0.5 * width
    local = np.array([[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]])
    s, c = np.sin(yaw)[:, None], np.cos(yaw)[:, None]
    x = cx[:, None] + c * local[None, :, 0] - s * local[None, :, 1]
    y = cy[:, None] + s * local[None, :, 0] + c * local[None, :, 1]
    return np.stack([x, y], axis=2)


def _inside_convex(pts: F64, poly: F64) -> npt.NDArray[np.bool_]:
    """pts (N, M, 2) inside the counter-clockwise quads poly (N, 4, 2), borders included."""
    a = poly
    b = np.roll(poly, -1, axis=1)
    e = b - a  # (N, 4, 2)
    d = pts[:, :, None, :] - a[:, None, :, :]  # (N, M, 4, 2)
    cross = e[:, None, :, 0] * d[..., 1] - e[:, None, :, 1] * d[..., 0]
    return np.all(cross >= -1e-12, axis=2)


def _segment_intersections(p: F64, q: F64) -> tuple[F64, npt.NDArray[np.bool_]]:
    """All 16 edge-edge intersections of quads p, q (N, 4, 2): points (N, 16, 2) and validity."""
    a0 = p[:, :, None, :]
    a1 = np.roll(p, -1, axis=1)[:, :, None, :]
    b0 = q[:, None, :, :]
    b1 = np.roll(q, -1, axis=1)[:, None, :, :]
    r = a1 - a0
    s = b1 - b0
    denom = r[..., 0] * s[..., 1] - r[..., 1] * s[..., 0]
    qp = b0 - a0
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (qp[..., 0] * s[..., 1] - qp[..., 1] * s[..., 0]) / denom
        u = (qp[..., 0] * r[..., 1] - qp[..., 1] * r[..., 0]) / denom
    ok = (np.abs(denom) > 1e-12) & (t >= 0) & (t <= 1) & (u >= 0) & (u <= 1)
    pts = a0 + np.nan_to_num(t)[..., None] * r
    n = p.shape[0]
    return pts.reshape(n, 16, 2), ok.reshape(n, 16)


def quad_intersection_area(p: F64, q: F64) -> F64:
    """Areas of the intersections of convex quads p[i] and q[i] (N, 4, 2), vectorised."""
    n = p.shape[0]
    if n == 0:
        return np.zeros(0)
    inter, inter_ok = _segment_intersections(p, q)
    pts = np.concatenate([p, q, inter], axis=1)  # (N, 24, 2)
    ok = np.concatenate([_inside_convex(p, q), _inside_convex(q, p), inter_ok], axis=1)
    count = ok.sum(axis=1)
    w = ok.astype(np.float64)
    centroid = (pts * w[..., None]).sum(axis=1) / np.maximum(count, 1)[:, None]
    ang = np.arctan2(pts[..., 1] - centroid[:, None, 1], pts[..., 0] - centroid[:, None, 0])
    ang = np.where(ok, ang, np.inf)
    order = np.argsort(ang, axis=1, kind="stable")
    sp = np.take_along_axis(pts, order[..., None], axis=1)
    sok = np.take_along_axis(ok, order, axis=1)
    # Invalid slots repeat the first vertex: they add zero-length edges to the shoelace sum.
    first = sp[:, :1, :]
    sp = np.where(sok[..., None], sp, first)
    nxt = np.roll(sp, -1, axis=1)
    area = 0.5 * np.abs((sp[..., 0] * nxt[..., 1] - sp[..., 1] * nxt[..., 0]).sum(axis=1))
    return np.where(count >= 3, area, 0.0)


def bev_iou_many(
    cx: F64, cy: F64, yaw: F64, length: float, width: float, gt: tuple[float, float, float]
) -> F64:
    """BEV IoU of N boxes sized length × width with one same-sized box at gt = (x, y, yaw)."""
    n = cx.shape[0]
    out = np.zeros(n)
    # Footprints farther apart than their diagonal cannot overlap.
    near = np.hypot(cx - gt[0], cy - gt[1]) < math.hypot(length, width)
    if not near.any():
        return out
    p = rect_corners(cx[near], cy[near], length, width, yaw[near])
    g = rect_corners(
        np.full(int(near.sum()), gt[0]),
        np.full(int(near.sum()), gt[1]),
        length,
        width,
        np.full(int(near.sum()), gt[2]),
    )
    inter = quad_intersection_area(p, g)
    area = length * width
    out[near] = inter / np.maximum(2 * area - inter, 1e-12)
    return out
