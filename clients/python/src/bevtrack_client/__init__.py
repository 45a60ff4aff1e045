"""Python client of the bevtrack tracking service: sessions over gRPC, numpy points in.

```python
from bevtrack_client import Client

with Client("localhost:50051") as client, client.session(box, points0, "Car") as session:
    for points in frames:
        result = session.track(points)   # result.box, result.score, result.candidates, ...
```
"""

from .aio import AsyncClient, AsyncSession
from .client import Client, Session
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
from .results import Candidate, SessionInfo, Timing, TrackResult

__all__ = [
    "AlreadyExistsError",
    "AsyncClient",
    "AsyncSession",
    "BevtrackError",
    "Box",
    "Candidate",
    "Client",
    "DeadlineExceededError",
    "FailedPreconditionError",
    "InternalError",
    "InvalidArgumentError",
    "NotFoundError",
    "OutOfRangeError",
    "Points",
    "ResourceExhaustedError",
    "Session",
    "SessionInfo",
    "Timing",
    "TrackResult",
    "UnauthenticatedError",
    "UnavailableError",
    "pack_points",
]
