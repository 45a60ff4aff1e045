"""Reading one tracklet of a KITTI tracking directory (and `bevtrack simulate`'s output, which
has the same layout): `training/velodyne/SSSS/FFFFFF.bin`, `training/label_02/SSSS.txt`,
`training/calib/SSSS.txt`.

Label boxes are in the rectified camera frame; `Tracklet.boxes` are in the velodyne frame the
server works in, placed as `bevtrack eval` places them (docs/protocol.md#coordinate-frames:
`R_rect` applied, box centre at half the height above the label's bottom face).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .points import Box, Points

_CALIB_KEYS = {"R_rect": ("R_rect", "R0_rect"), "Tr_velo_cam": ("Tr_velo_cam", "Tr_velo_to_cam")}


@dataclass(frozen=True)
class Tracklet:
    """One object's labelled frames, in frame order."""

    scene: int
    track_id: int
    object_class: str
    frames: tuple[int, ...]
    boxes: tuple[Box, ...]


def _training(root: str | Path) -> Path:
    return Path(root) / "training"


def velo_to_cam(calib_path: str | Path) -> np.ndarray:
    """The 4×4 velodyne → rectified camera map (`R_rect · Tr_velo_cam`) of a calib file."""
    values: dict[str, list[float]] = {}
    for line in Path(calib_path).read_text().splitlines():
        key, _, rest = line.strip().partition(" ")
        if key:
            values[key.rstrip(":")] = [float(v) for v in rest.split()]

    def find(name: str, n: int) -> np.ndarray:
        for key in _CALIB_KEYS[name]:
            if len(values.get(key, ())) == n:
                return np.array(values[key])
        raise ValueError(f"{calib_path}: no {' or '.join(_CALIB_KEYS[name])} with {n} values")

    rect, tr = np.eye(4), np.eye(4)
    rect[:3, :3] = find("R_rect", 9).reshape(3, 3)
    tr[:3, :] = find("Tr_velo_cam", 12).reshape(3, 4)
    return rect @ tr


def _wrap(a: float) -> float:
    """An angle in (−π, π]."""
    r = math.fmod(a, math.tau)
    return r - math.tau if r > math.pi else r + math.tau if r <= -math.pi else r


def load_tracklet(root: str | Path, scene: int, track_id: int) -> Tracklet:
    """The labelled frames and velodyne boxes of object `track_id` of `scene`."""
    label = _training(root) / "label_02" / f"{scene:04d}.txt"
    cam_to_velo = np.linalg.inv(velo_to_cam(_training(root) / "calib" / f"{scene:04d}.txt"))
    rows = []
    for n, line in enumerate(label.read_text().splitlines(), 1):
        cols = line.split()
        if len(cols) < 17:
            raise ValueError(f"{label}:{n}: {len(cols)} columns, a label row has 17 or 18")
        if int(cols[1]) == track_id:
            rows.append((int(cols[0]), cols[2], [float(v) for v in cols[10:17]]))
    if not rows:
        raise ValueError(f"{label} has no object with track id {track_id}")
    rows.sort(key=lambda r: r[0])
    boxes = []
    for _, _, (h, w, length, x, y, z, rotation_y) in rows:
        cx, cy, cz, _ = cam_to_velo @ np.array([x, y - 0.5 * h, z, 1.0])
        yaw = _wrap(-rotation_y - math.pi / 2)
        boxes.append(Box(float(cx), float(cy), float(cz), length, w, h, yaw))
    frames = tuple(r[0] for r in rows)
    return Tracklet(scene, track_id, rows[0][1], frames, tuple(boxes))


def load_scan(root: str | Path, scene: int, frame: int) -> Points:
    """One velodyne scan as (N, 4) float32: x, y, z, reflectance."""
    path = _training(root) / "velodyne" / f"{scene:04d}" / f"{frame:06d}.bin"
    data = np.fromfile(path, dtype="<f4")
    if data.size % 4:
        raise ValueError(f"{path}: {data.size * 4} bytes is not a whole number of 16-byte points")
    return data.reshape(-1, 4)
