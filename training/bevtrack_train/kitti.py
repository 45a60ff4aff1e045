"""KITTI tracking data (real or simulated), mirroring the Rust crate's `src/kitti`.

Layout under a root holding `training/`: `velodyne/SSSS/FFFFFF.bin` (float32 × 4 per point),
`label_02/SSSS.txt` (17 columns, 18 with a score), `calib/SSSS.txt` (`R_rect`/`R0_rect`,
`Tr_velo_cam`/`Tr_velo_to_cam`, with or without a colon). Labels are bottom-face centres in
(rectified) cam0; a label becomes a velodyne box as `Calib::label_to_box` does:
centre = inv(R_rect · Tr_velo_cam) · (x, y − h/2, z) (R_rect dropped when `apply_rect` is false),
yaw = wrap(−ry − π/2). Tracklets: rows of one (scene, track_id) with exactly the class asked
for (Van never merged into Car), sorted by frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt

from .geometry import Box, wrap_angle

CLASS_NAMES = {
    "Car": "Car",
    "Van": "Van",
    "Truck": "Truck",
    "Pedestrian": "Pedestrian",
    "Person_sitting": "Person_sitting",
    "Person": "Person_sitting",
    "Cyclist": "Cyclist",
    "Tram": "Tram",
    "Misc": "Misc",
    "DontCare": "DontCare",
}
SOT_CLASSES = ("Car", "Pedestrian", "Van", "Cyclist")

R_RECT_KEYS = ("R_rect", "R0_rect")
TR_VELO_CAM_KEYS = ("Tr_velo_cam", "Tr_velo_to_cam")


class KittiError(ValueError):
    """Malformed KITTI input; the message names the file and line."""


@dataclass(frozen=True)
class LabelRow:
    frame: int
    track_id: int
    cls: str
    truncated: float
    occluded: int
    alpha: float
    bbox2d: tuple[float, float, float, float]
    h: float
    w: float
    l: float  # noqa: E741
    x: float
    y: float
    z: float
    rotation_y: float
    score: float | None = None


_COLUMNS = (
    "truncated",
    "occluded",
    "alpha",
    "x1",
    "y1",
    "x2",
    "y2",
    "h",
    "w",
    "l",
    "x",
    "y",
    "z",
    "rotation_y",
    "score",
)


def read_label_file(path: Path) -> list[LabelRow]:
    """A tracking label file: 17 columns per row (18 with a score)."""
    rows: list[LabelRow] = []
    try:
        text = path.read_text()
    except OSError as e:
        raise KittiError(f"{path}: {e}") from e
    for line_no, line in enumerate(text.splitlines(), start=1):
        f = line.split()
        if not f:
            continue
        if len(f) not in (17, 18):
            raise KittiError(
                f"{path}:{line_no}: expected 17 columns (18 with a score), found {len(f)}"
            )
        try:
            frame = int(f[0])
            if frame < 0:
                raise ValueError
        except ValueError as e:
            raise KittiError(
                f"{path}:{line_no}: column 1 (frame): '{f[0]}' is not a frame number"
            ) from e
        try:
            track_id = int(f[1])
        except ValueError as e:
            raise KittiError(
                f"{path}:{line_no}: column 2 (track_id): '{f[1]}' is not an integer"
            ) from e
        if f[2] not in CLASS_NAMES:
            raise KittiError(f"{path}:{line_no}: unknown object class '{f[2]}'")
        nums = []
        for i, raw in enumerate(f[3:]):
            try:
                v = float(raw)
            except ValueError as e:
                raise KittiError(
                    f"{path}:{line_no}: column {i + 4} ({_COLUMNS[i]}): '{raw}' is not a number"
                ) from e
            if not math.isfinite(v):
                raise KittiError(
                    f"{path}:{line_no}: column {i + 4} ({_COLUMNS[i]}): {raw} is not finite"
                )
            nums.append(v)
        rows.append(
            LabelRow(
                frame,
                track_id,
                CLASS_NAMES[f[2]],
                nums[0],
                int(nums[1]),
                nums[2],
                (nums[3], nums[4], nums[5], nums[6]),
                nums[7],
                nums[8],
                nums[9],
                nums[10],
                nums[11],
                nums[12],
                nums[13],
                nums[14] if len(nums) == 15 else None,
            )
        )
    return rows


@dataclass(frozen=True)
class Calib:
    r_rect: npt.NDArray[np.float64]  # (3, 3)
    tr_velo_cam: npt.NDArray[np.float64]  # (3, 4)

    @staticmethod
    def read(path: Path) -> Calib:
        try:
            text = path.read_text()
        except OSError as e:
            raise KittiError(f"{path}: {e}") from e
        entries: dict[str, tuple[list[float], int]] = {}
        for line_no, line in enumerate(text.splitlines(), start=1):
            parts = line.split()
            if not parts:
                continue
            key = parts[0].rstrip(":")
            vals = []
            for raw in parts[1:]:
                try:
                    v = float(raw)
                except ValueError as e:
                    raise KittiError(f"{path}:{line_no}: key {key}: '{raw}' is not a number") from e
                if not math.isfinite(v):
                    raise KittiError(f"{path}:{line_no}: key {key}: {raw} is not finite")
                vals.append(v)
            entries.setdefault(key, (vals, line_no))

        def required(keys: tuple[str, str], n: int) -> list[float]:
            for k in keys:
                if k in entries:
                    vals, line_no = entries[k]
                    if len(vals) != n:
                        raise KittiError(
                            f"{path}:{line_no}: key {k}: expected {n} values, found {len(vals)}"
                        )
                    return vals
            raise KittiError(f"{path}: missing calibration key {keys[0]} (or {keys[1]})")

        calib = Calib(
            np.array(required(R_RECT_KEYS, 9), dtype=np.float64).reshape(3, 3),
            np.array(required(TR_VELO_CAM_KEYS, 12), dtype=np.float64).reshape(3, 4),
        )
        for rect in (True, False):
            if abs(np.linalg.det(calib.velo_to_cam(rect)[:, :3])) < 1e-12:
                raise KittiError(f"{path}: R_rect · Tr_velo_cam is singular")
        return calib

    def velo_to_cam(self, apply_rect: bool) -> npt.NDArray[np.float64]:
        """3×4 velodyne → cam0, rectified when `apply_rect`."""
        if apply_rect:
            return np.concatenate(
                [
                    self.r_rect @ self.tr_velo_cam[:, :3],
                    (self.r_rect @ self.tr_velo_cam[:, 3])[:, None],
                ],
                axis=1,
            )
        return self.tr_velo_cam.copy()

    def label_to_box(self, row: LabelRow, apply_rect: bool) -> Box:
        m = self.velo_to_cam(apply_rect)
        rot, t = m[:, :3], m[:, 3]
        cam = np.array([row.x, row.y - 0.5 * row.h, row.z])
        c = np.linalg.solve(rot, cam - t)
        return Box(
            float(c[0]),
            float(c[1]),
            float(c[2]),
            row.l,
            row.w,
            row.h,
            wrap_angle(-row.rotation_y - math.pi / 2),
        )


def velodyne_path(root: Path, scene: int, frame: int) -> Path:
    return root / "training" / "velodyne" / f"{scene:04d}" / f"{frame:06d}.bin"


def label_path(root: Path, scene: int) -> Path:
    return root / "training" / "label_02" / f"{scene:04d}.txt"


def calib_path(root: Path, scene: int) -> Path:
    return root / "training" / "calib" / f"{scene:04d}.txt"


def read_velodyne(path: Path) -> npt.NDArray[np.float32]:
    """(N, 4) float32 points (x, y, z, reflectance)."""
    try:
        data = np.fromfile(path, dtype="<f4")
    except OSError as e:
        raise KittiError(f"{path}: {e}") from e
    if data.size % 4 != 0:
        raise KittiError(
            f"{path}: size {data.size * 4} bytes is not a multiple of 16 (float32 × 4)"
        )
    return data.reshape(-1, 4)


@dataclass(frozen=True)
class TrackletFrame:
    frame: int
    box: Box
    occluded: int
    truncated: float


@dataclass
class Tracklet:
    scene: int
    track_id: int
    cls: str
    frames: list[TrackletFrame] = field(default_factory=list)


class Dataset:
    """A KITTI tracking data set on disk."""

    def __init__(self, root: Path | str, apply_rect: bool = True):
        self.root = Path(root)
        self.apply_rect = apply_rect
        label_dir = self.root / "training" / "label_02"
        if not label_dir.is_dir():
            raise KittiError(f"{label_dir}: label directory does not exist")
        self.scenes = sorted(
            int(p.stem) for p in label_dir.glob("*.txt") if len(p.stem) == 4 and p.stem.isdigit()
        )
        if not self.scenes:
            raise KittiError(f"{label_dir}: no label files (SSSS.txt) found")

    def tracklets(self, scenes: list[int], cls: str) -> list[Tracklet]:
        """Tracklets of `scenes`: `cls` (exact class) or "All" (Car, Van, Pedestrian, Cyclist)."""
        wanted = set(SOT_CLASSES) if cls == "All" else {CLASS_NAMES.get(cls, cls)}
        out: list[Tracklet] = []
        for scene in scenes:
            if scene not in self.scenes:
                continue
            rows = [r for r in read_label_file(label_path(self.root, scene)) if r.cls in wanted]
            if not rows:
                continue
            calib = Calib.read(calib_path(self.root, scene))
            groups: dict[int, Tracklet] = {}
            for r in rows:
                t = groups.setdefault(r.track_id, Tracklet(scene, r.track_id, r.cls))
                if t.cls != r.cls:
                    raise KittiError(
                        f"{label_path(self.root, scene)}: track {r.track_id} changes class from "
                        f"{t.cls} to {r.cls} at frame {r.frame}"
                    )
                t.frames.append(
                    TrackletFrame(
                        r.frame, calib.label_to_box(r, self.apply_rect), r.occluded, r.truncated
                    )
                )
            for tid in sorted(groups):
                t = groups[tid]
                t.frames.sort(key=lambda f: f.frame)
                out.append(t)
        return out

    def load_points(self, scene: int, frame: int) -> npt.NDArray[np.float32]:
        """A frame's points; a missing file is one dummy point at the origin (published loaders)."""
        p = velodyne_path(self.root, scene, frame)
        if not p.exists():
            return np.zeros((1, 4), dtype=np.float32)
        return read_velodyne(p)
