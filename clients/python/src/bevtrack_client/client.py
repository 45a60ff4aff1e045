"""The blocking client: one `Track` stream per session, over a `grpc` channel."""

from __future__ import annotations

import queue
import time
from collections.abc import Callable, Iterable, Iterator
from types import TracebackType
from typing import Generic, TypeVar

import grpc

from ._proto import tracker_pb2 as pb
from ._proto import tracker_pb2_grpc as pb_grpc
from ._requests import (
    CHANNEL_OPTIONS,
    END,
    RESUME_TIMEOUT_S,
    Settings,
    Target,
    backoff,
    channel_credentials,
    frame_request,
    metadata,
    multi_frame_request,
    multi_result_of,
    multi_start_request,
    result_of,
    resume_request,
    start_request,
    target_and_tls,
)
from .errors import BevtrackError, NotFoundError, UnavailableError, from_rpc_error
from .points import BoxLike, Points
from .results import MultiTrackResult, SessionInfo, TrackResult

_CLOSE = None  # ends the request iterator: a half-close
R = TypeVar("R")
T = TypeVar("T", TrackResult, MultiTrackResult)
S = TypeVar("S", bound="_StreamSession")  # type: ignore[type-arg]


class _Stream:
    """A `Track` call driven one message at a time: each request gets exactly one response."""

    def __init__(self, stub: pb_grpc.TrackerStub, md: tuple[tuple[str, str], ...]) -> None:
        self._requests: queue.SimpleQueue[pb.TrackRequest | None] = queue.SimpleQueue()
        self._call = stub.Track(self._iterate(), metadata=md)
        self.broken = False
        # Requests whose caller stopped waiting (Ctrl-C): their answers are read and dropped
        # first, so that answers stay matched to requests.
        self._unanswered = 0

    def _iterate(self) -> Iterator[pb.TrackRequest]:
        while (request := self._requests.get()) is not _CLOSE:
            yield request

    def _receive(self) -> pb.TrackResponse:
        try:
            response: pb.TrackResponse = next(self._call)
        except grpc.RpcError as e:
            self._finish()
            raise from_rpc_error(e) from e
        except StopIteration:
            self._finish()
            raise UnavailableError(
                "the server ended the stream without an answer; resume() the session"
            ) from None
        self._unanswered -= 1
        return response

    def send(self, request: pb.TrackRequest) -> None:
        """Sends a request without waiting for its answer (`receive` reads answers in order)."""
        if self.broken:
            raise UnavailableError(
                "this session's stream has ended; call resume() to re-attach to the session"
            )
        self._requests.put(request)
        self._unanswered += 1

    def receive(self) -> pb.TrackResponse:
        """The answer to the oldest request sent and not yet answered."""
        return self._receive()

    def drop_unanswered(self) -> None:
        """Reads and drops the answers nobody waited for, so that answers stay matched."""
        while self._unanswered and not self.broken:
            self._receive()

    def exchange(self, request: pb.TrackRequest) -> pb.TrackResponse:
        self.drop_unanswered()
        self.send(request)
        return self._receive()

    def end(self) -> None:
        """Sends `end` and waits for the server to finish the stream (it closes the session)."""
        self._requests.put(END)
        self._requests.put(_CLOSE)
        self.broken = True
        try:
            for _ in self._call:
                pass
        except grpc.RpcError as e:
            raise from_rpc_error(e) from e

    def _finish(self) -> None:
        """Marks the call over and lets gRPC's thread out of the request iterator."""
        self.broken = True
        self._requests.put(_CLOSE)

    def cancel(self) -> None:
        self._call.cancel()
        self._finish()


class _StreamSession(Generic[T]):
    """What a single- and a multi-target session share: the stream, `start` and `last`, resume
    and close."""

    #: Reads a response of this kind of session (its in-band error raised).
    _parse: Callable[[pb.TrackResponse], T]

    def __init__(self, client: Client, stream: _Stream, first: T) -> None:
        self._client = client
        self._stream = stream
        self.start = first
        self.last = first
        self.id: str = first.session_id  # type: ignore[attr-defined]
        self._closed = False

    @property
    def next_seq(self) -> int:
        """The seq the next frame gets: one more than the last applied frame's."""
        return self.last.seq + 1  # type: ignore[attr-defined]

    def _exchange(self, request: pb.TrackRequest) -> T:
        result = type(self)._parse(self._stream.exchange(request))
        self.last = result
        return result

    def _pipelined(self, requests: Iterator[pb.TrackRequest], pipeline: int) -> Iterator[T]:
        """Sends `requests` with up to `pipeline` unanswered and yields their results in order.
        A refused frame raises; the frames sent after it are refused too (out of order), and
        their answers are dropped by the next exchange."""
        if pipeline < 1:
            raise ValueError(f"pipeline must be at least 1, got {pipeline}")
        self._stream.drop_unanswered()
        in_flight = 0
        for request in requests:
            self._stream.send(request)
            in_flight += 1
            if in_flight == pipeline:
                in_flight -= 1
                yield self._take()
        for _ in range(in_flight):
            yield self._take()

    def _take(self) -> T:
        result = type(self)._parse(self._stream.receive())
        self.last = result
        return result

    def resume(self, timeout: float = RESUME_TIMEOUT_S) -> T:
        """After the stream failed (a dropped connection, a draining server), re-attaches to the
        session on a new stream and returns the last applied frame's result again; tracking
        goes on from `next_seq`. On a live stream there is nothing to resume: returns `last`.
        """
        if not self._stream.broken:
            return self.last
        self._stream, self.last = self._client._reattach(self.id, timeout, type(self)._parse)
        return self.last

    def close(self) -> None:
        """Ends the session: `end` on a live stream, else `CloseSession` by id (a session
        already gone is fine)."""
        if self._closed:
            return
        self._closed = True
        if not self._stream.broken:
            self._stream.end()
            return
        try:
            self._client.close_session(self.id)
        except NotFoundError:
            pass

    def __enter__(self: S) -> S:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        broken = self._stream.broken
        try:
            self.close()
        except BevtrackError:
            # After a failed stream closing is a courtesy; never mask the block's own error.
            if exc is None and not broken:
                raise


class Session(_StreamSession[TrackResult]):
    """One tracking session on its own `Track` stream. Not safe to share between threads.

    `start` is the seq-0 result (the initial box, score 1); `last` the latest result.
    """

    _parse = staticmethod(result_of)

    def track(
        self,
        points: Points,
        *,
        timestamp_us: int = 0,
        oracle_box: BoxLike | None = None,
        seq: int | None = None,
    ) -> TrackResult:
        """Tracks the object into `points` ((N, 3) or (N, 4) float32) and returns the result.

        A refused frame raises (`ResourceExhaustedError`, `InvalidArgumentError`, …) and leaves
        the session as it was, so the same frame may be sent again. `seq` defaults to
        `next_seq`; resending `last.seq` replays its answer.
        """
        request = frame_request(
            self.next_seq if seq is None else seq, points, timestamp_us, oracle_box
        )
        return self._exchange(request)

    def track_all(
        self, frames: Iterable[Points], *, pipeline: int = 2, timestamp_us: int = 0
    ) -> Iterator[TrackResult]:
        """Tracks the object through `frames` in order, yielding each frame's result.

        Up to `pipeline` frames are sent before the oldest is answered, so the server decodes
        the next frame while the last one steps (`pipeline=1` is `track` in a loop). A refused
        frame raises with `last` the last frame applied; the session goes on from `next_seq`.
        Frames arrive from `frames` as the results are taken: it may be a live source.
        """
        first = self.next_seq
        requests = (
            frame_request(first + i, points, timestamp_us, None) for i, points in enumerate(frames)
        )
        return self._pipelined(requests, pipeline)


class MultiSession(_StreamSession[MultiTrackResult]):
    """A multi-target session on its own `Track` stream: several objects followed through one
    stream of frames, each frame sent once. Not safe to share between threads.

    `start` is the seq-0 result (a line per starting target, each `joined`); `last` the latest.
    """

    _parse = staticmethod(multi_result_of)

    def track(
        self,
        points: Points,
        *,
        add: tuple[Target, ...] | list[Target] = (),
        drop: tuple[str, ...] | list[str] = (),
        hold: tuple[str, ...] | list[str] = (),
        oracles: dict[str, BoxLike] | None = None,
        timestamp_us: int = 0,
        seq: int | None = None,
    ) -> MultiTrackResult:
        """Steps every target into `points`, after dropping `drop` and adding `add` (they join
        on this frame, at their boxes); the targets in `hold` sit this frame out. A refused
        frame raises and leaves the session as it was; a target's own problem is its line's
        `error`."""
        request = multi_frame_request(
            self.next_seq if seq is None else seq,
            points,
            timestamp_us,
            tuple(add),
            tuple(drop),
            tuple(hold),
            oracles or {},
        )
        return self._exchange(request)


class Client:
    """A connection to `bevtrack serve`'s gRPC port.

    `addr` is `host:port`, or `http://host:port` / `https://host:port`. `tls=True` (or
    `https://`, or `root_certificates`) connects over TLS, checking the server against
    `root_certificates` (PEM bytes) or the system's roots. `api_key` is sent as
    `authorization: Bearer …` on every call. `timeout` (seconds) bounds the unary calls.
    """

    def __init__(
        self,
        addr: str,
        api_key: str | None = None,
        *,
        tls: bool | None = None,
        root_certificates: bytes | None = None,
        timeout: float | None = None,
    ) -> None:
        target, use_tls = target_and_tls(addr, tls)
        if use_tls or root_certificates is not None:
            creds = channel_credentials(root_certificates)
            self._channel = grpc.secure_channel(target, creds, options=CHANNEL_OPTIONS)
        else:
            self._channel = grpc.insecure_channel(target, options=CHANNEL_OPTIONS)
        self._stub = pb_grpc.TrackerStub(self._channel)
        self._api_key = api_key
        self.timeout = timeout

    def _open(
        self,
        start: pb.TrackRequest,
        session_id: str | None,
        parse: Callable[[pb.TrackResponse], R] = result_of,  # type: ignore[assignment]
    ) -> tuple[_Stream, R]:
        stream = _Stream(self._stub, metadata(self._api_key, session_id))
        try:
            return stream, parse(stream.exchange(start))
        except BaseException:
            stream.cancel()
            raise

    def session(
        self,
        init_box: BoxLike,
        points: Points,
        object_class: str = "Car",
        *,
        session_id: str | None = None,
        seed: int | None = None,
        top_k: int = 0,
        search: str | None = None,
        candidates: int | None = None,
        aggregation: str | None = None,
        scorer: str | None = None,
    ) -> Session:
        """Starts a session on the object in `init_box` (7 numbers, velodyne frame) with the
        first frame's `points`. Unset settings take the server's; `session_id=None` lets the
        server pick one; `top_k` candidates come back with each result."""
        settings = Settings(search, candidates, aggregation, scorer)
        request = start_request(init_box, points, object_class, session_id, seed, top_k, settings)
        stream, first = self._open(request, session_id)
        return Session(self, stream, first)

    def multi_session(
        self,
        points: Points,
        targets: tuple[Target, ...] | list[Target] = (),
        *,
        object_class: str = "",
        session_id: str | None = None,
        seed: int | None = None,
        top_k: int = 0,
        search: str | None = None,
        candidates: int | None = None,
        aggregation: str | None = None,
        scorer: str | None = None,
    ) -> MultiSession:
        """Starts a multi-target session on the first frame's `points` with `targets` (none is
        fine: they may join with frames). The settings here are every target's defaults, for
        those it starts with and those added later."""
        settings = Settings(search, candidates, aggregation, scorer)
        request = multi_start_request(
            points, tuple(targets), object_class, session_id, seed, top_k, settings
        )
        stream, first = self._open(request, session_id, multi_result_of)
        return MultiSession(self, stream, first)

    def resume(self, session_id: str, timeout: float = RESUME_TIMEOUT_S) -> Session:
        """Re-attaches to a live session by id (after a dropped stream); `Session.last` is
        the last applied frame's result. A server that cannot be reached yet is tried again
        (growing pauses) for up to `timeout` seconds."""
        stream, last = self._reattach(session_id, timeout)
        return Session(self, stream, last)

    def _reattach(
        self,
        session_id: str,
        timeout: float,
        parse: Callable[[pb.TrackResponse], R] = result_of,  # type: ignore[assignment]
    ) -> tuple[_Stream, R]:
        # Right after a connection broke the channel may still try the dead transport once.
        deadline = time.monotonic() + timeout
        for pause in backoff():
            try:
                return self._open(resume_request(session_id), session_id, parse)
            except UnavailableError:
                if time.monotonic() + pause > deadline:
                    raise
            time.sleep(pause)
        raise AssertionError("backoff() never ends")

    def _unary(self, method: Callable[..., R], request: object) -> R:
        try:
            return method(request, metadata=metadata(self._api_key), timeout=self.timeout)
        except grpc.RpcError as e:
            raise from_rpc_error(e) from e

    def get_session(self, session_id: str) -> SessionInfo:
        reply = self._unary(self._stub.GetSession, pb.GetSessionRequest(session_id=session_id))
        return SessionInfo.from_proto(reply)

    def list_sessions(self) -> list[SessionInfo]:
        reply = self._unary(self._stub.ListSessions, pb.ListSessionsRequest())
        return [SessionInfo.from_proto(s) for s in reply.sessions]

    def close_session(self, session_id: str) -> SessionInfo:
        """Closes a session by id (one this client no longer streams, say)."""
        request = pb.CloseSessionRequest(session_id=session_id)
        return SessionInfo.from_proto(self._unary(self._stub.CloseSession, request))

    def close(self) -> None:
        """Closes the channel. Open streams are cancelled, which the server reads as their end:
        it closes their sessions (only a broken connection leaves a session to resume)."""
        self._channel.close()

    def __enter__(self) -> Client:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
