"""What the server answers: a tracked frame and a session's summary."""

from __future__ import annotations

from dataclasses import dataclass

from ._proto import tracker_pb2 as pb
from .errors import BevtrackError, from_frame_error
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


def _candidates(message: pb.TrackResponse | pb.TargetResult) -> tuple[Candidate, ...]:
    return tuple(Candidate(Box.from_proto(c.box), c.score, c.index) for c in message.candidates)


def _timing(t: pb.Timing) -> Timing:
    return Timing(t.queue_us, t.inference_us, t.total_us)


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
            candidates=_candidates(r),
            timing=_timing(r.timing),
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


@dataclass(frozen=True)
class TargetResult:
    """One target's answer to a frame of a multi-target session.

    `error` is set (and `box` None) when the target has no result on this frame: a refused
    change (an unknown drop, a duplicate or failing add), or a failed step. After an
    `InternalError` the target has left the session; after any other it steps on the next
    frame. `joined` marks the frame it joined on (`box` is then the box it was added with).
    """

    target_id: str
    box: Box | None
    score: float
    candidates: tuple[Candidate, ...]
    num_candidates: int
    confidence: float | None
    state: str
    joined: bool
    timing: Timing | None
    error: BevtrackError | None = None

    @classmethod
    def from_proto(cls, t: pb.TargetResult) -> TargetResult:
        error = from_frame_error(t.error.code, t.error.message) if t.HasField("error") else None
        return cls(
            target_id=t.target_id,
            box=Box.from_proto(t.box) if t.HasField("box") else None,
            score=t.score,
            candidates=_candidates(t),
            num_candidates=t.num_candidates,
            confidence=t.confidence if t.HasField("confidence") else None,
            state=_state(t.state),
            joined=t.joined,
            timing=_timing(t.timing) if t.HasField("timing") else None,
            error=error,
        )


@dataclass(frozen=True)
class MultiTrackResult:
    """The answer to one frame of a multi-target session: a line per target, in join order
    (the targets that stepped, then those the frame added), then one per refused change."""

    session_id: str
    seq: int
    timestamp_us: int
    targets: tuple[TargetResult, ...]
    timing: Timing
    batch_size: int

    def __getitem__(self, target_id: str) -> TargetResult:
        """The first line of `target_id`: its result, or its error (a refused add of an id the
        session holds already is a second line of that id; see `errors`)."""
        for t in self.targets:
            if t.target_id == target_id:
                return t
        raise KeyError(f"no line for target {target_id!r} at seq {self.seq}")

    def errors(self) -> list[tuple[str, BevtrackError]]:
        """Every line that has no result on this frame: (target id, why), in order."""
        return [(t.target_id, t.error) for t in self.targets if t.error is not None]

    def boxes(self) -> dict[str, Box]:
        """The box of every target with a result on this frame."""
        return {t.target_id: t.box for t in self.targets if t.box is not None}

    @classmethod
    def from_proto(cls, r: pb.TrackResponse) -> MultiTrackResult:
        return cls(
            session_id=r.session_id,
            seq=r.seq,
            timestamp_us=r.timestamp_us,
            targets=tuple(TargetResult.from_proto(t) for t in r.targets),
            timing=_timing(r.timing),
            batch_size=r.batch_size,
        )
