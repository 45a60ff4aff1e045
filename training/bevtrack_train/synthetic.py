"""A tiny KITTI-format data set written from Python, for tests and smoke runs without the Rust
simulator: a ground plane and box-shaped cars driving straight, with a non-trivial calibration."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .geometry import Box, wrap_angle


def _rotation_xyz(rx: float, ry: float, rz: float) -> np.ndarray:
    cx, sx, cy, sy, cz, sz = (
        math.cos(rx),
        math.sin(rx),
        math.cos(ry),
        math.sin(ry),
        math.cos(rz),
        math.sin(rz),
    )
    rxm = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    rym = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rzm = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return rzm @ rym @ rxm


def default_calib() -> tuple[np.ndarray, np.ndarray]:
    """(R_rect 3×3, Tr_velo_cam 3×4) shaped like KITTI's (axes swap, small tilts, R_rect ≠ I)."""
    axes = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
    rot = _rotation_xyz(-0.002, 0.004, 0.0012) @ axes
    t = -(rot @ np.array([0.27, 0.0, -0.07]))
    return _rotation_xyz(0.0041, -0.0085, 0.0101), np.concatenate([rot, t[:, None]], axis=1)


def write_calib(
    path: Path, r_rect: np.ndarray, tr: np.ndarray, detection_style: bool = False
) -> None:
    p = [721.5, 0.0, 609.5, 0.0, 0.0, 721.5, 172.8, 0.0, 0.0, 0.0, 1.0, 0.0]
    fmt = lambda v: " ".join(f"{x:.12e}" for x in np.ravel(v))  # noqa: E731
    lines = [f"P{i}: {fmt(p)}  " for i in range(4)]
    if detection_style:
        lines += [f"R0_rect: {fmt(r_rect)}  ", f"Tr_velo_to_cam: {fmt(tr)}  "]
    else:
        lines += [f"R_rect {fmt(r_rect)}  ", f"Tr_velo_cam {fmt(tr)}  "]
    lines.append(f"Tr_imu_velo {fmt(np.concatenate([np.eye(3), np.zeros((3, 1))], axis=1))}  ")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")


def box_to_label_line(
    frame: int, track_id: int, cls: str, b: Box, r_rect: np.ndarray, tr: np.ndarray
) -> str:
    m = r_rect @ tr[:, :3]
    c = m @ np.array(b.center()) + r_rect @ tr[:, 3]
    ry = wrap_angle(-b.yaw - math.pi / 2)
    vals = [0.0, 0.0, 0.0, 0.0, b.h, b.w, b.l, c[0], c[1] + 0.5 * b.h, c[2], ry]
    return f"{frame} {track_id} {cls} 0 0 -10.000000 " + " ".join(
        f"{v:.6f}" for v in [*vals[:4], *vals[4:]]
    )


def box_surface_points(b: Box, density: float, rng: np.random.Generator) -> np.ndarray:
    """Points on the four sides and the roof of a box (velodyne frame)."""
    pts = []
    hl, hw, hh = b.l / 2, b.w / 2, b.h / 2
    faces = [
        (np.array([hl, 0, 0]), np.array([0, hw, 0]), np.array([0, 0, hh])),
        (np.array([-hl, 0, 0]), np.array([0, hw, 0]), np.array([0, 0, hh])),
        (np.array([0, hw, 0]), np.array([hl, 0, 0]), np.array([0, 0, hh])),
        (np.array([0, -hw, 0]), np.array([hl, 0, 0]), np.array([0, 0, hh])),
        (np.array([0, 0, hh]), np.array([hl, 0, 0]), np.array([0, hw, 0])),
    ]
    for c, u, v in faces:
        area = 4 * np.linalg.norm(u) * np.linalg.norm(v)
        n = max(1, int(area * density))
        a = rng.uniform(-1, 1, (n, 1))
        bb = rng.uniform(-1, 1, (n, 1))
        pts.append(c + a * u + bb * v)
    local = np.concatenate(pts)
    return b.to_world(local)


def write_dataset(
    root: Path, scenes: list[int], frames: int = 12, cars: int = 2, seed: int = 0
) -> None:
    """Writes `training/{velodyne,label_02,calib}` for `scenes` under root."""
    rng = np.random.default_rng(seed)
    r_rect, tr = default_calib()
    for scene in scenes:
        write_calib(
            root / "training" / "calib" / f"{scene:04d}.txt",
            r_rect,
            tr,
            detection_style=scene % 2 == 1,
        )
        starts = []
        for _ in range(cars):
            yaw = rng.uniform(-math.pi, math.pi)
            starts.append((rng.uniform(5, 25), rng.uniform(-8, 8), yaw, rng.uniform(0.3, 1.2)))
        lines = []
        for f in range(frames):
            pts = [
                np.stack(
                    [
                        rng.uniform(-5, 40, 3000),
                        rng.uniform(-15, 15, 3000),
                        np.full(3000, -1.7) + rng.normal(0, 0.02, 3000),
                    ],
                    axis=1,
                )
            ]
            for tid, (x0, y0, yaw, speed) in enumerate(starts):
                b = Box(
                    x0 + f * speed * math.cos(yaw),
                    y0 + f * speed * math.sin(yaw),
                    -0.95,
                    3.9,
                    1.6,
                    1.5,
                    yaw,
                )
                lines.append(box_to_label_line(f, tid, "Car", b, r_rect, tr))
                pts.append(box_surface_points(b, 60.0, rng))
            cloud = np.concatenate(pts)
            arr = np.concatenate([cloud, rng.uniform(0, 1, (cloud.shape[0], 1))], axis=1).astype(
                "<f4"
            )
            vp = root / "training" / "velodyne" / f"{scene:04d}" / f"{f:06d}.bin"
            vp.parent.mkdir(parents=True, exist_ok=True)
            arr.tofile(vp)
        lines.append(
            "0 -1 DontCare -1 -1 -10.000000 0.0 0.0 10.0 10.0 -1000.000000 -1000.000000 "
            "-1000.000000 -10.000000 -1.000000 -1.000000 -1.000000"
        )
        lp = root / "training" / "label_02" / f"{scene:04d}.txt"
        lp.parent.mkdir(parents=True, exist_ok=True)
        lp.write_text("\n".join(lines) + "\n")
