"""The asyncio client (`grpc.aio`): the same shape as `bevtrack_client.Client`, awaited."""

from __future__ import annotations

import asyncio
import time
from collections.abc import AsyncIterable, AsyncIterator, Awaitable, Callable, Iterable
from types import TracebackType
from typing import Any, Generic, TypeVar

import grpc
import grpc.aio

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
from .errors import (
    BevtrackError,
    NotFoundError,
    UnavailableError,
    error_for,
    from_rpc_error,
    retry_after_of,
)
from .points import BoxLike, Points
from .results import MultiTrackResult, SessionInfo, TrackResult

R = TypeVar("R")
P = TypeVar("P")
T = TypeVar("T", TrackResult, MultiTrackResult)
S = TypeVar("S", bound="_AsyncStreamSession")  # type: ignore[type-arg]


async def _aiter(items: Iterable[P] | AsyncIterable[P]) -> AsyncIterator[P]:
    if isinstance(items, AsyncIterable):
        async for item in items:
            yield item
    else:
        for item in items:
            yield item


class _AsyncStream:
    """A `Track` call driven one message at a time: each request gets exactly one response."""

    def __init__(self, stub: pb_grpc.TrackerStub, md: tuple[tuple[str, str], ...]) -> None:
        self._call: Any = stub.Track(metadata=md)
        self.broken = False
        # The read of the last request's answer. A caller cancelled while awaiting it (a
        # timeout around `track`) must not cancel the read, since grpc.aio would cancel the
        # whole call and the server would close the session; the next exchange drops it.
        self._reading: asyncio.Future[Any] | None = None
        self._unanswered = 0

    async def _receive(self) -> pb.TrackResponse:
        assert self._reading is not None
        try:
            response: pb.TrackResponse = await asyncio.shield(self._reading)
        except asyncio.CancelledError:
            if self._reading.cancelled():
                self.broken = True
            raise
        except (grpc.aio.AioRpcError, asyncio.InvalidStateError) as e:
            self.broken = True
            raise await self._status_error(e) from e
        finally:
            if self._reading.done():
                self._reading = None
        if response is grpc.aio.EOF:
            self.broken = True
            raise UnavailableError(
                "the server ended the stream without an answer; resume() the session"
            )
        return response

    async def send(self, request: pb.TrackRequest) -> None:
        """Writes a request without waiting for its answer (`receive` reads answers in order)."""
        if self.broken:
            raise UnavailableError(
                "this session's stream has ended; call resume() to re-attach to the session"
            )
        try:
            await self._call.write(request)
        except (grpc.aio.AioRpcError, asyncio.InvalidStateError) as e:
            self.broken = True
            raise await self._status_error(e) from e
        except asyncio.CancelledError:
            # Whether the request left is unknown, so the stream cannot be trusted any more.
            self.cancel()
            raise
        self._unanswered += 1

    async def receive(self) -> pb.TrackResponse:
        """The answer to the oldest request written and not yet answered."""
        if self._reading is None:
            self._reading = asyncio.ensure_future(self._call.read())
        response = await self._receive()
        self._unanswered -= 1
        return response

    async def drop_unanswered(self) -> None:
        """Reads and drops the answers nobody waited for (a caller cancelled while awaiting
        one, frames sent after a refused one), so that answers stay matched to requests."""
        while self._unanswered and not self.broken:
            await self.receive()

    async def exchange(self, request: pb.TrackRequest) -> pb.TrackResponse:
        await self.drop_unanswered()
        await self.send(request)
        return await self.receive()

    async def _status_error(self, error: Exception) -> BevtrackError:
        """The call's own final status: a write to a call the server already ended (a refused
        key, say) fails with a generic error of its own, not the server's status."""
        code = await self._call.code()
        if code is None or code is grpc.StatusCode.OK:
            return from_rpc_error(error)  # type: ignore[arg-type]
        details = await self._call.details()
        return error_for(
            code,
            details or code.name,
            retry_after=retry_after_of(await self._call.trailing_metadata()),
        )

    async def end(self) -> None:
        """Sends `end` and waits for the server to finish the stream (it closes the session)."""
        self.broken = True
        try:
            if self._reading is not None:
                await self._reading  # the answer nobody waited for
            await self._call.write(END)
            await self._call.done_writing()
            while await self._call.read() is not grpc.aio.EOF:
                pass
        except grpc.aio.AioRpcError as e:
            raise from_rpc_error(e) from e

    def cancel(self) -> None:
        self.broken = True
        self._call.cancel()


class _AsyncStreamSession(Generic[T]):
    """What the asyncio single- and multi-target sessions share (see `client._StreamSession`)."""

    _parse: Callable[[pb.TrackResponse], T]

    def __init__(self, client: AsyncClient, stream: _AsyncStream, first: T) -> None:
        self._client = client
        self._stream = stream
        self.start = first
        self.last = first
        self.id: str = first.session_id  # type: ignore[attr-defined]
        self._closed = False

    @property
    def next_seq(self) -> int:
        return self.last.seq + 1  # type: ignore[attr-defined]

    async def _exchange(self, request: pb.TrackRequest) -> T:
        result = type(self)._parse(await self._stream.exchange(request))
        self.last = result
        return result

    async def _pipelined(
        self, requests: AsyncIterator[pb.TrackRequest], pipeline: int
    ) -> AsyncIterator[T]:
        """Writes `requests` with up to `pipeline` unanswered and yields their results in order
        (see `client._StreamSession._pipelined`)."""
        if pipeline < 1:
            raise ValueError(f"pipeline must be at least 1, got {pipeline}")
        await self._stream.drop_unanswered()
        in_flight = 0
        async for request in requests:
            await self._stream.send(request)
            in_flight += 1
            if in_flight == pipeline:
                in_flight -= 1
                yield await self._take()
        for _ in range(in_flight):
            yield await self._take()

    async def _take(self) -> T:
        result = type(self)._parse(await self._stream.receive())
        self.last = result
        return result

    async def resume(self, timeout: float = RESUME_TIMEOUT_S) -> T:
        """After the stream failed, re-attaches on a new stream and returns the last applied
        frame's result again; on a live stream returns `last` (see `Session.resume`)."""
        if not self._stream.broken:
            return self.last
        self._stream, self.last = await self._client._reattach(self.id, timeout, type(self)._parse)
        return self.last

    async def close(self) -> None:
        """Ends the session: `end` on a live stream, else `CloseSession` by id (a session
        already gone is fine)."""
        if self._closed:
            return
        self._closed = True
        if not self._stream.broken:
            await self._stream.end()
            return
        try:
            await self._client.close_session(self.id)
        except NotFoundError:
            pass

    async def __aenter__(self: S) -> S:
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        broken = self._stream.broken
        try:
            await self.close()
        except BevtrackError:
            # After a failed stream closing is a courtesy; never mask the block's own error.
            if exc is None and not broken:
                raise


class AsyncSession(_AsyncStreamSession[TrackResult]):
    """One tracking session on its own `Track` stream (see `bevtrack_client.Session`)."""

    _parse = staticmethod(result_of)

    async def track(
        self,
        points: Points,
        *,
        timestamp_us: int = 0,
        oracle_box: BoxLike | None = None,
        seq: int | None = None,
    ) -> TrackResult:
        """Tracks the object into `points`; see `Session.track`."""
        request = frame_request(
            self.next_seq if seq is None else seq, points, timestamp_us, oracle_box
        )
        return await self._exchange(request)

    def track_all(
        self,
        frames: Iterable[Points] | AsyncIterable[Points],
        *,
        pipeline: int = 2,
        timestamp_us: int = 0,
    ) -> AsyncIterator[TrackResult]:
        """Tracks the object through `frames` (an iterable or an async iterable), yielding
        each frame's result with up to `pipeline` frames unanswered; see `Session.track_all`."""
        first = self.next_seq

        async def requests() -> AsyncIterator[pb.TrackRequest]:
            i = 0
            async for points in _aiter(frames):
                yield frame_request(first + i, points, timestamp_us, None)
                i += 1

        return self._pipelined(requests(), pipeline)


class AsyncMultiSession(_AsyncStreamSession[MultiTrackResult]):
    """A multi-target session on its own `Track` stream (see `bevtrack_client.MultiSession`)."""

    _parse = staticmethod(multi_result_of)

    async def track(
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
        """Steps every target into `points`; see `MultiSession.track`."""
        request = multi_frame_request(
            self.next_seq if seq is None else seq,
            points,
            timestamp_us,
            tuple(add),
            tuple(drop),
            tuple(hold),
            oracles or {},
        )
        return await self._exchange(request)


class AsyncClient:
    """An asyncio connection to `bevtrack serve`; the arguments are `Client`'s."""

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
            self._channel = grpc.aio.secure_channel(target, creds, options=CHANNEL_OPTIONS)
        else:
            self._channel = grpc.aio.insecure_channel(target, options=CHANNEL_OPTIONS)
        self._stub = pb_grpc.TrackerStub(self._channel)
        self._api_key = api_key
        self.timeout = timeout

    async def _open(
        self,
        start: pb.TrackRequest,
        session_id: str | None,
        parse: Callable[[pb.TrackResponse], R] = result_of,  # type: ignore[assignment]
    ) -> tuple[_AsyncStream, R]:
        stream = _AsyncStream(self._stub, metadata(self._api_key, session_id))
        try:
            return stream, parse(await stream.exchange(start))
        except BaseException:
            stream.cancel()
            raise

    async def session(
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
    ) -> AsyncSession:
        """Starts a session; see `Client.session`."""
        settings = Settings(search, candidates, aggregation, scorer)
        request = start_request(init_box, points, object_class, session_id, seed, top_k, settings)
        stream, first = await self._open(request, session_id)
        return AsyncSession(self, stream, first)

    async def multi_session(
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
    ) -> AsyncMultiSession:
        """Starts a multi-target session; see `Client.multi_session`."""
        settings = Settings(search, candidates, aggregation, scorer)
        request = multi_start_request(
            points, tuple(targets), object_class, session_id, seed, top_k, settings
        )
        stream, first = await self._open(request, session_id, multi_result_of)
        return AsyncMultiSession(self, stream, first)

    async def resume(self, session_id: str, timeout: float = RESUME_TIMEOUT_S) -> AsyncSession:
        """Re-attaches to a live session by id; `last` is its last applied frame's result."""
        stream, last = await self._reattach(session_id, timeout)
        return AsyncSession(self, stream, last)

    async def _reattach(
        self,
        session_id: str,
        timeout: float,
        parse: Callable[[pb.TrackResponse], R] = result_of,  # type: ignore[assignment]
    ) -> tuple[_AsyncStream, R]:
        deadline = time.monotonic() + timeout
        for pause in backoff():
            try:
                return await self._open(resume_request(session_id), session_id, parse)
            except UnavailableError:
                if time.monotonic() + pause > deadline:
                    raise
            await asyncio.sleep(pause)
        raise AssertionError("backoff() never ends")

    async def _unary(self, method: Callable[..., Awaitable[R]], request: object) -> R:
        try:
            return await method(request, metadata=metadata(self._api_key), timeout=self.timeout)
        except grpc.aio.AioRpcError as e:
            raise from_rpc_error(e) from e

    async def get_session(self, session_id: str) -> SessionInfo:
        request = pb.GetSessionRequest(session_id=session_id)
        return SessionInfo.from_proto(await self._unary(self._stub.GetSession, request))

    async def list_sessions(self) -> list[SessionInfo]:
        reply = await self._unary(self._stub.ListSessions, pb.ListSessionsRequest())
        return [SessionInfo.from_proto(s) for s in reply.sessions]

    async def close_session(self, session_id: str) -> SessionInfo:
        request = pb.CloseSessionRequest(session_id=session_id)
        return SessionInfo.from_proto(await self._unary(self._stub.CloseSession, request))

    async def close(self) -> None:
        """Closes the channel; open streams are cancelled and the server closes their sessions."""
        await self._channel.close()

    async def __aenter__(self) -> AsyncClient:
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        await self.close()
