"""What the server answers: a tracked frame and a session's summary."""

from __future__ import annotations

from dataclasses import dataclass

from ._proto import tracker_pb2 as pb
from .points import Box


@dataclass(frozen=True)
class Candidate:
    """One scored candidate box; `index` is its position in the frame's proposal order."""

    box: Box
    score: float
    index: int


@dataclass(frozen=True)
class Timing:
    """Where the frame's time went on the server, in microseconds."""

    queue_us: int
    inference_us: int
    total_us: int


def _state(value: int) -> str:
    """`TRACKING`, `LOST` or `REACQUIRED`; unset (a server before states existed) is TRACKING."""
    if value == pb.TRACK_STATE_UNSPECIFIED or value not in pb.TrackState.values():
        return "TRACKING"
    return pb.TrackState.Name(value).removeprefix("TRACK_STATE_")


@dataclass(frozen=True)
class TrackResult:
    """The answer to one frame (seq 0: the session's start, the initial box with score 1)."""

    session_id: str
    seq: int
    timestamp_us: int
    box: Box
    score: float
    candidates: tuple[Candidate, ...]
    timing: Timing
    batch_size: int
    num_candidates: int
    #: The calibrated probability that `box` is still on the target; None on seq 0 and when
    #: the server has no calibration for the session's class and settings.
    confidence: float | None = None
    #: The track's state after this frame: TRACKING, LOST or REACQUIRED.
    state: str = "TRACKING"

    @classmethod
    def from_proto(cls, r: pb.TrackResponse) -> TrackResult:
        return cls(
            session_id=r.session_id,
            seq=r.seq,
            timestamp_us=r.timestamp_us,
            box=Box.from_proto(r.box),
            score=r.score,
            candidates=tuple(
                Candidate(Box.from_proto(c.box), c.score, c.index) for c in r.candidates
            ),
            timing=Timing(r.timing.queue_us, r.timing.inference_us, r.timing.total_us),
            batch_size=r.batch_size,
            num_candidates=r.num_candidates,
            confidence=r.confidence if r.HasField("confidence") else None,
            state=_state(r.state),
        )


@dataclass(frozen=True)
class SessionInfo:
    """A session as `GetSession`, `ListSessions` and `CloseSession` report it."""

    session_id: str
    object_class: str
    last_seq: int
    last_box: Box
    last_score: float
    frames: int
    idle_seconds: float
    seed: int
    top_k: int
    #: The last frame's confidence (None as in TrackResult) and the track's state.
    last_confidence: float | None = None
    state: str = "TRACKING"

    @classmethod
    def from_proto(cls, s: pb.SessionInfo) -> SessionInfo:
        return cls(
            session_id=s.session_id,
            object_class=s.object_class,
            last_seq=s.last_seq,
            last_box=Box.from_proto(s.last_box),
            last_score=s.last_score,
            frames=s.frames,
            idle_seconds=s.idle_seconds,
            seed=s.seed,
            top_k=s.top_k,
            last_confidence=s.last_confidence if s.HasField("last_confidence") else None,
            state=_state(s.state),
        )
