"""Python client of the bevtrack tracking service: sessions over gRPC, numpy points in.

```python
from bevtrack_client import Client

with Client("localhost:50051") as client, client.session(box, points0, "Car") as session:
    for points in frames:
        result = session.track(points)   # result.box, result.score, result.candidates, ...
```

Several objects through one stream of frames (each frame sent once):

```python
from bevtrack_client import Client, Target

with Client("localhost:50051") as client, client.multi_session(
    points0, [Target("car-1", box1, "Car"), Target("ped-4", box4, "Pedestrian")]
) as session:
    r = session.track(points1, add=[Target("car-7", box7, "Car")], drop=["ped-4"])
    r["car-1"].box, r.boxes()
```
"""

from ._requests import Settings, Target
from .aio import AsyncClient, AsyncMultiSession, AsyncSession
from .client import Client, MultiSession, Session
from .errors import (
    AlreadyExistsError,
    BevtrackError,
    DeadlineExceededError,
    FailedPreconditionError,
    InternalError,
    InvalidArgumentError,
    NotFoundError,
    OutOfRangeError,
    ResourceExhaustedError,
    UnauthenticatedError,
    UnavailableError,
)
from .points import Box, Points, pack_points
from .results import (
    Candidate,
    MultiTrackResult,
    SessionInfo,
    TargetResult,
    Timing,
    TrackResult,
)

__all__ = [
    "AlreadyExistsError",
    "AsyncClient",
    "AsyncMultiSession",
    "AsyncSession",
    "BevtrackError",
    "Box",
    "Candidate",
    "Client",
    "DeadlineExceededError",
    "FailedPreconditionError",
    "InternalError",
    "InvalidArgumentError",
    "MultiSession",
    "MultiTrackResult",
    "NotFoundError",
    "OutOfRangeError",
    "Points",
    "ResourceExhaustedError",
    "Session",
    "SessionInfo",
    "Settings",
    "Target",
    "TargetResult",
    "Timing",
    "TrackResult",
    "UnauthenticatedError",
    "UnavailableError",
    "pack_points",
]
