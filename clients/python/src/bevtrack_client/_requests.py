"""Request messages and channel set-up shared by the sync and asyncio clients."""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass

import grpc

from ._proto import tracker_pb2 as pb
from .errors import from_frame_error
from .points import Box, BoxLike, Points, pack_points
from .results import MultiTrackResult, TrackResult

SEARCHES = ("exhaustive", "kalman", "particle", "rpn")
AGGREGATIONS = ("previous", "first", "first-and-previous", "all")
SCORERS = ("chamfer", "siamese")


@dataclass(frozen=True)
class Settings:
    """Per-session tracker settings; `None` takes the server's (see docs/serving.md)."""

    search: str | None = None
    candidates: int | None = None
    aggregation: str | None = None
    scorer: str | None = None

    def check(self) -> None:
        """Refuses a spelling the server does not know (it checks the ranges itself)."""
        _check_choice("search", self.search, SEARCHES)
        _check_choice("aggregation", self.aggregation, AGGREGATIONS)
        _check_choice("scorer", self.scorer, SCORERS)

    def apply(self, message: pb.Start | pb.Target) -> None:
        """Sets the settings that are not `None` on a start or a target."""
        self.check()
        for name in ("search", "candidates", "aggregation", "scorer"):
            value = getattr(self, name)
            if value is not None:
                setattr(message, name, value)


def _check_choice(name: str, value: str | None, allowed: tuple[str, ...]) -> None:
    if value is not None and value not in allowed:
        raise ValueError(f"{name} {value!r} is not one of {', '.join(allowed)}")


def start_request(
    init_box: BoxLike,
    points: Points,
    object_class: str,
    session_id: str | None,
    seed: int | None,
    top_k: int,
    settings: Settings,
) -> pb.TrackRequest:
    """The `start` of a new session (the server validates the values' ranges)."""
    settings.check()
    start = pb.Start(
        session_id=session_id or "",
        object_class=object_class,
        init_box=Box.of(init_box).to_proto(),
        init_points=pack_points(points, "init points"),
        top_k=top_k,
    )
    if seed is not None:
        start.seed = seed
    settings.apply(start)
    return pb.TrackRequest(start=start)


@dataclass(frozen=True)
class Target:
    """One object of a multi-target session as it joins: its id (unique in the session), its
    box in the frame it joins on, and settings of its own (`None` takes the session's)."""

    target_id: str
    init_box: BoxLike
    object_class: str | None = None
    seed: int | None = None
    top_k: int | None = None
    settings: Settings = Settings()

    def to_proto(self) -> pb.Target:
        t = pb.Target(
            target_id=self.target_id,
            object_class=self.object_class or "",
            init_box=Box.of(self.init_box).to_proto(),
        )
        if self.seed is not None:
            t.seed = self.seed
        if self.top_k is not None:
            t.top_k = self.top_k
        self.settings.apply(t)
        return t


def multi_start_request(
    points: Points,
    targets: tuple[Target, ...],
    object_class: str,
    session_id: str | None,
    seed: int | None,
    top_k: int,
    settings: Settings,
) -> pb.TrackRequest:
    """The `start` of a multi-target session; the settings are its targets' defaults."""
    request = start_request(
        (0, 0, 0, 1, 1, 1, 0), points, object_class, session_id, seed, top_k, settings
    )
    request.start.ClearField("init_box")
    request.start.multi_target = True
    request.start.targets.extend(t.to_proto() for t in targets)
    return request


def multi_frame_request(
    seq: int,
    points: Points,
    timestamp_us: int,
    add: tuple[Target, ...],
    drop: tuple[str, ...],
    hold: tuple[str, ...],
    oracles: dict[str, BoxLike],
) -> pb.TrackRequest:
    """A frame of a multi-target session with its changes."""
    request = frame_request(seq, points, timestamp_us, None)
    frame = request.frame
    frame.add_targets.extend(t.to_proto() for t in add)
    frame.drop_targets.extend(drop)
    frame.hold_targets.extend(hold)
    for target_id, box in oracles.items():
        frame.target_oracles.append(
            pb.TargetOracle(target_id=target_id, oracle_box=Box.of(box).to_proto())
        )
    return request


def resume_request(session_id: str) -> pb.TrackRequest:
    if not session_id:
        raise ValueError("resume needs the id of the session to re-attach to")
    return pb.TrackRequest(start=pb.Start(session_id=session_id, resume=True))


def frame_request(
    seq: int, points: Points, timestamp_us: int, oracle_box: BoxLike | None
) -> pb.TrackRequest:
    frame = pb.Frame(seq=seq, timestamp_us=timestamp_us, points=pack_points(points))
    if oracle_box is not None:
        frame.oracle_box.CopyFrom(Box.of(oracle_box).to_proto())
    return pb.TrackRequest(frame=frame)


END = pb.TrackRequest(end=pb.End())

#: How long `resume` keeps trying a server it cannot reach (seconds).
RESUME_TIMEOUT_S = 10.0


def backoff() -> Iterator[float]:
    """Pauses between tries: 50 ms, doubling, at most 1 s."""
    pause = 0.05
    while True:
        yield pause
        pause = min(pause * 2, 1.0)


def result_of(response: pb.TrackResponse) -> TrackResult:
    """The response as a result, or its in-band error raised."""
    if response.HasField("error"):
        raise from_frame_error(response.error.code, response.error.message)
    return TrackResult.from_proto(response)


def multi_result_of(response: pb.TrackResponse) -> MultiTrackResult:
    """A multi-target response as a result (each target's error on its own line), or the
    frame's in-band error raised."""
    if response.HasField("error"):
        raise from_frame_error(response.error.code, response.error.message)
    return MultiTrackResult.from_proto(response)


def metadata(api_key: str | None, session_id: str | None = None) -> tuple[tuple[str, str], ...]:
    """Call metadata: the Bearer key, and `x-session-id` for balancers that route on it."""
    md: list[tuple[str, str]] = []
    if api_key is not None:
        md.append(("authorization", f"Bearer {api_key}"))
    # gRPC refuses other header values outright; the server then names the bad id itself.
    if session_id and session_id.isascii() and session_id.isprintable():
        md.append(("x-session-id", session_id))
    return tuple(md)


def target_and_tls(addr: str, tls: bool | None) -> tuple[str, bool]:
    """`host:port` and whether to use TLS, from `addr` (`https://` implies TLS, `http://` not)."""
    for scheme, implied in (("https://", True), ("http://", False)):
        if addr.startswith(scheme):
            if tls is not None and tls != implied:
                raise ValueError(f"{addr!r} says {scheme} but tls={tls}")
            return addr[len(scheme) :].rstrip("/"), implied
    return addr, bool(tls)


def channel_credentials(
    root_certificates: bytes | None,
) -> grpc.ChannelCredentials:
    """TLS credentials: the given PEM roots, else the system's."""
    return grpc.ssl_channel_credentials(root_certificates=root_certificates)


#: The unary calls are safe to repeat, so gRPC retries them on UNAVAILABLE: right after a
#: connection broke, the channel may still send one call on the dead transport. `Track` is not
#: retried by gRPC (a repeated start could create a second session); `resume` retries itself.
_RETRY_UNARY = {
    "methodConfig": [
        {
            "name": [
                {"service": "bevtrack.v1.Tracker", "method": m}
                for m in ("GetSession", "ListSessions", "CloseSession")
            ],
            "retryPolicy": {
                "maxAttempts": 4,
                "initialBackoff": "0.05s",
                "maxBackoff": "1s",
                "backoffMultiplier": 2,
                "retryableStatusCodes": ["UNAVAILABLE"],
            },
        }
    ]
}

#: Frames can be as large as the server allows (200k points); gRPC's default 4 MB receive
#: limit is for answers, which are small, so only the send side is lifted.
CHANNEL_OPTIONS = (
    ("grpc.max_send_message_length", -1),
    ("grpc.enable_retries", 1),
    ("grpc.service_config", json.dumps(_RETRY_UNARY)),
)
