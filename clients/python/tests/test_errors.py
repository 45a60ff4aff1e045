"""Every refusal the server gives arrives as its exception class, with its code and message."""

from __future__ import annotations

import asyncio
import time
from concurrent.futures import ThreadPoolExecutor

import grpc
import numpy as np
import pytest
from conftest import INIT_BOX, KEY, LIMITED_KEY, free_port

import bevtrack_client as bt
from bevtrack_client import AsyncClient, Client
from bevtrack_client.errors import error_for, from_frame_error


def test_a_bad_start_box_is_invalid_argument(server, frames):
    with Client(server.grpc) as client, pytest.raises(bt.InvalidArgumentError) as e:
        client.session((10, 2, -0.9, 0.0, 1.6, 1.5, 0), frames[0])
    assert e.value.code is grpc.StatusCode.INVALID_ARGUMENT and not e.value.in_band
    assert "init_box" in e.value.message


@pytest.mark.parametrize("session_id", ["é-car", "a b", "x" * 200])
def test_a_bad_session_id_is_invalid_argument_naming_it(server, frames, session_id):
    with Client(server.grpc) as client, pytest.raises(bt.InvalidArgumentError) as e:
        client.session(INIT_BOX, frames[0], session_id=session_id)
    assert "session_id" in e.value.message and "printable ASCII" in e.value.message


def test_bad_points_are_an_in_band_error_and_the_stream_goes_on(server, frames):
    bad = frames[1].copy()
    bad[5, 0] = np.nan
    with Client(server.grpc) as client, client.session(INIT_BOX, frames[0]) as session:
        with pytest.raises(bt.InvalidArgumentError) as e:
            session.track(bad)
        assert e.value.in_band and e.value.code is grpc.StatusCode.INVALID_ARGUMENT
        assert "finite" in e.value.message
        assert session.track(frames[1]).seq == 1


def test_an_id_in_use_is_already_exists(server, frames):
    with Client(server.grpc) as client, client.session(INIT_BOX, frames[0], session_id="dup"):
        with pytest.raises(bt.AlreadyExistsError) as e:
            client.session(INIT_BOX, frames[0], session_id="dup")
        assert e.value.code is grpc.StatusCode.ALREADY_EXISTS and "dup" in e.value.message


def test_an_unknown_session_is_not_found(server):
    with Client(server.grpc) as client:
        for call in (lambda: client.resume("no-such"), lambda: client.get_session("no-such")):
            with pytest.raises(bt.NotFoundError) as e:
                call()
            assert e.value.code is grpc.StatusCode.NOT_FOUND and "no-such" in e.value.message


def test_a_frame_out_of_order_is_failed_precondition_and_the_last_one_replays(server, frames):
    with Client(server.grpc) as client, client.session(INIT_BOX, frames[0]) as session:
        first = session.track(frames[1])
        with pytest.raises(bt.FailedPreconditionError) as e:
            session.track(frames[2], seq=5)
        assert e.value.in_band and "2" in e.value.message
        assert session.track(frames[1], seq=1).box == first.box
        assert session.track(frames[2]).seq == 2


def test_a_missing_or_wrong_key_is_unauthenticated(keyed_server, frames):
    for key in (None, "wrong-key-0123456789abcdef"):
        with Client(keyed_server.grpc, api_key=key) as client:
            with pytest.raises(bt.UnauthenticatedError) as e:
                client.session(INIT_BOX, frames[0])
            assert e.value.code is grpc.StatusCode.UNAUTHENTICATED and "API key" in e.value.message
            with pytest.raises(bt.UnauthenticatedError):
                client.list_sessions()
    with Client(keyed_server.grpc, api_key=KEY) as client, client.session(INIT_BOX, frames[0]):
        assert len(client.list_sessions()) == 1


def test_a_full_session_quota_is_resource_exhausted(keyed_server, frames):
    with Client(keyed_server.grpc, api_key=LIMITED_KEY) as client:
        with client.session(INIT_BOX, frames[0]):
            with pytest.raises(bt.ResourceExhaustedError) as e:
                client.session(INIT_BOX, frames[0])
        assert e.value.code is grpc.StatusCode.RESOURCE_EXHAUSTED
        assert "limited" in e.value.message and e.value.retry_after == 1.0


def test_a_message_over_the_size_limit_is_out_of_range(keyed_server, frames):
    big = np.zeros((20_000, 4), np.float32)  # 320 kB packed, over --max-message-bytes 200000
    with Client(keyed_server.grpc, api_key=KEY) as client, pytest.raises(bt.OutOfRangeError) as e:
        client.session(INIT_BOX, big)
    assert e.value.code is grpc.StatusCode.OUT_OF_RANGE


def test_no_server_is_unavailable(frames):
    with Client(f"127.0.0.1:{free_port()}") as client, pytest.raises(bt.UnavailableError) as e:
        client.session(INIT_BOX, frames[0])
    assert e.value.code is grpc.StatusCode.UNAVAILABLE


def test_a_frame_past_its_deadline_is_deadline_exceeded(strict_server, frames):
    with Client(strict_server.grpc) as client:
        slow = client.session(INIT_BOX, frames[0], search="exhaustive", candidates=4096)
        with slow, client.session(INIT_BOX, frames[0]) as late:
            with ThreadPoolExecutor(1) as pool:
                busy = pool.submit(slow.track, frames[1])
                time.sleep(0.05)  # the slow frame reaches the one worker first
                with pytest.raises(bt.DeadlineExceededError) as e:
                    late.track(frames[1])
                assert busy.result().seq == 1
            assert e.value.in_band and e.value.code is grpc.StatusCode.DEADLINE_EXCEEDED
            assert "deadline" in e.value.message
            assert late.track(frames[1]).seq == 1


def test_async_errors_are_the_same_classes(keyed_server, frames):
    async def refused() -> None:
        async with AsyncClient(keyed_server.grpc, api_key="wrong-key-0123456789abcdef") as c:
            await c.session(INIT_BOX, frames[0])

    with pytest.raises(bt.UnauthenticatedError):
        asyncio.run(refused())

    async def not_found() -> None:
        async with AsyncClient(keyed_server.grpc, api_key=KEY) as c:
            await c.resume("no-such")

    with pytest.raises(bt.NotFoundError):
        asyncio.run(not_found())


@pytest.mark.parametrize(
    ("number", "cls"),
    [
        (3, bt.InvalidArgumentError),
        (4, bt.DeadlineExceededError),
        (5, bt.NotFoundError),
        (6, bt.AlreadyExistsError),
        (8, bt.ResourceExhaustedError),
        (9, bt.FailedPreconditionError),
        (11, bt.OutOfRangeError),
        (13, bt.InternalError),
        (14, bt.UnavailableError),
        (16, bt.UnauthenticatedError),
    ],
)
def test_each_in_band_code_number_maps_to_its_class(number, cls):
    e = from_frame_error(number, "why")
    assert type(e) is cls and e.code.value[0] == number and e.message == "why"
    assert isinstance(e, bt.BevtrackError) and str(e) == f"{e.code.name}: why"


def test_a_code_without_a_class_is_the_base_class():
    e = error_for(grpc.StatusCode.ABORTED, "x")
    assert type(e) is bt.BevtrackError and e.code is grpc.StatusCode.ABORTED
