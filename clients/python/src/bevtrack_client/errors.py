"""The server's errors as Python exceptions, one class per gRPC status code it uses.

A status that ends a call (`grpc.RpcError`) and an in-band frame error on a `Track` stream
(`TrackResponse.error`, after which the stream stays open) raise the same classes, so callers
handle, say, `ResourceExhaustedError` the same way whichever path it came by.
"""

from __future__ import annotations

import grpc


class BevtrackError(Exception):
    """A refused or failed call: `code` is the gRPC status code, `message` the server's text."""

    code: grpc.StatusCode = grpc.StatusCode.UNKNOWN

    def __init__(
        self,
        message: str,
        code: grpc.StatusCode | None = None,
        *,
        in_band: bool = False,
        retry_after: float | None = None,
    ) -> None:
        super().__init__(message)
        if code is not None:
            self.code = code
        self.message = message
        #: True for a frame the stream answered with an error and kept open.
        self.in_band = in_band
        #: Seconds the server asked to wait before retrying (`retry-after`), when it said.
        self.retry_after = retry_after

    def __str__(self) -> str:
        return f"{self.code.name}: {self.message}"


class InvalidArgumentError(BevtrackError):
    """A malformed request: bad box or points, unknown setting, bad session id."""

    code = grpc.StatusCode.INVALID_ARGUMENT


class NotFoundError(BevtrackError):
    """Unknown, closed or evicted session (or another tenant's)."""

    code = grpc.StatusCode.NOT_FOUND


class AlreadyExistsError(BevtrackError):
    """The session id is in use."""

    code = grpc.StatusCode.ALREADY_EXISTS


class FailedPreconditionError(BevtrackError):
    """A frame out of order: its seq is not one more than the last applied frame's."""

    code = grpc.StatusCode.FAILED_PRECONDITION


class ResourceExhaustedError(BevtrackError):
    """The server or the tenant's quota is full; retry after `retry_after` seconds."""

    code = grpc.StatusCode.RESOURCE_EXHAUSTED


class OutOfRangeError(BevtrackError):
    """A message over the server's size limit (`--max-message-bytes`)."""

    code = grpc.StatusCode.OUT_OF_RANGE


class UnauthenticatedError(BevtrackError):
    """Missing or wrong API key."""

    code = grpc.StatusCode.UNAUTHENTICATED


class UnavailableError(BevtrackError):
    """The server cannot be reached, is warming up or draining."""

    code = grpc.StatusCode.UNAVAILABLE


class DeadlineExceededError(BevtrackError):
    """The frame or call passed its deadline."""

    code = grpc.StatusCode.DEADLINE_EXCEEDED


class InternalError(BevtrackError):
    """The tracker failed on this frame, or the server failed."""

    code = grpc.StatusCode.INTERNAL


_BY_CODE: dict[grpc.StatusCode, type[BevtrackError]] = {
    cls.code: cls
    for cls in (
        InvalidArgumentError,
        NotFoundError,
        AlreadyExistsError,
        FailedPreconditionError,
        ResourceExhaustedError,
        OutOfRangeError,
        UnauthenticatedError,
        UnavailableError,
        DeadlineExceededError,
        InternalError,
    )
}
_BY_NUMBER: dict[int, grpc.StatusCode] = {c.value[0]: c for c in grpc.StatusCode}


def error_for(
    code: grpc.StatusCode,
    message: str,
    *,
    in_band: bool = False,
    retry_after: float | None = None,
) -> BevtrackError:
    """The exception of `code`'s class (`BevtrackError` itself for codes without one)."""
    cls = _BY_CODE.get(code, BevtrackError)
    return cls(message, code, in_band=in_band, retry_after=retry_after)


def from_frame_error(number: int, message: str) -> BevtrackError:
    """An in-band `FrameError` (a google.rpc.Code number) as an exception."""
    code = _BY_NUMBER.get(number, grpc.StatusCode.UNKNOWN)
    return error_for(code, message, in_band=True)


def retry_after_of(metadata: object) -> float | None:
    """The `retry-after` seconds of a call's trailing metadata, when it has them."""
    for item in metadata or ():  # type: ignore[attr-defined]
        key, value = item
        if key == "retry-after":
            try:
                return float(value)
            except ValueError:
                return None
    return None


def _ask(error: object, name: str) -> object:
    """`error.name()`, for the accessors sync and asyncio call errors both have."""
    method = getattr(error, name, None)
    return method() if callable(method) else None


def from_rpc_error(error: grpc.RpcError) -> BevtrackError:
    """A failed call (sync or asyncio) as an exception; `__cause__` keeps the original."""
    code = _ask(error, "code")
    if not isinstance(code, grpc.StatusCode):
        code = grpc.StatusCode.UNKNOWN
    details = _ask(error, "details")
    message = details if isinstance(details, str) and details else str(error)
    return error_for(code, message, retry_after=retry_after_of(_ask(error, "trailing_metadata")))
