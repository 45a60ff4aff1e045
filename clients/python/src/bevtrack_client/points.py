"""Points and boxes between numpy and the wire format of `bevtrack.v1`."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, TypeAlias

import numpy as np
import numpy.typing as npt

from ._proto import tracker_pb2 as pb

#: What `track` and `session` accept as points: an (N, 3) or (N, 4) float32 array.
Points = npt.NDArray[np.float32]


def pack_points(points: object, field: str = "points") -> pb.PointCloud:
    """`points` as the proto's packed little-endian f32 rows.

    The array must already be float32, C-contiguous, native little-endian and (N, 3) or (N, 4)
    with N ≥ 1: nothing is converted silently, because a conversion is a copy of the whole scan.
    The one copy made is the packed bytes themselves (`ndarray.tobytes`).
    """
    if not isinstance(points, np.ndarray):
        raise ValueError(
            f"{field} must be a numpy array of shape (N, 3) or (N, 4) and dtype float32, "
            f"not {type(points).__name__}; use np.asarray(points, dtype=np.float32)"
        )
    if points.ndim != 2 or points.shape[1] not in (3, 4):
        raise ValueError(
            f"{field} has shape {points.shape}; it must be (N, 3) (x, y, z) or (N, 4) "
            "(x, y, z, intensity)"
        )
    if points.shape[0] == 0:
        raise ValueError(f"{field} has no points; a frame needs at least one")
    if points.dtype != np.dtype("<f4"):
        raise ValueError(
            f"{field} has dtype {points.dtype.str}; it must be little-endian float32 "
            "('<f4'): convert once with points.astype('<f4')"
        )
    if not points.flags.c_contiguous:
        raise ValueError(
            f"{field} is not C-contiguous (a slice or a transpose); pass "
            "np.ascontiguousarray(points)"
        )
    return pb.PointCloud(
        data=points.tobytes(),
        num_points=points.shape[0],
        point_dim=points.shape[1],
    )


@dataclass(frozen=True)
class Box:
    """A 3D box in the velodyne frame: centre (m), length along the heading, width, height (m)
    and yaw about +z (rad)."""

    x: float
    y: float
    z: float
    l: float  # noqa: E741 (the proto's and KITTI's name)
    w: float
    h: float
    yaw: float

    @classmethod
    def of(cls, value: BoxLike) -> Box:
        """A box from a `Box` or any 7 numbers `x, y, z, l, w, h, yaw`."""
        if isinstance(value, Box):
            return value
        values = [float(v) for v in np.asarray(value, dtype=np.float64).reshape(-1)]
        if len(values) != 7:
            raise ValueError(f"a box needs 7 values x, y, z, l, w, h, yaw; got {len(values)}")
        if not all(math.isfinite(v) for v in values):
            raise ValueError(f"a box's values must be finite; got {values}")
        return cls(*values)

    @classmethod
    def from_proto(cls, b: pb.Box3D) -> Box:
        return cls(b.x, b.y, b.z, b.l, b.w, b.h, b.yaw)

    def to_proto(self) -> pb.Box3D:
        return pb.Box3D(x=self.x, y=self.y, z=self.z, l=self.l, w=self.w, h=self.h, yaw=self.yaw)

    def distance(self, other: Box) -> float:
        """The distance between the two boxes' centres (m), the Precision metric's error."""
        return math.dist((self.x, self.y, self.z), (other.x, other.y, other.z))

    def as_tuple(self) -> tuple[float, float, float, float, float, float, float]:
        return (self.x, self.y, self.z, self.l, self.w, self.h, self.yaw)


#: A box: a `Box`, or 7 numbers x, y, z, l, w, h, yaw (a sequence or an array).
BoxLike: TypeAlias = Box | Sequence[float] | npt.NDArray[np.floating[Any]]
