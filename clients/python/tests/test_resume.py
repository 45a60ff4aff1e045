"""Resuming a session by id after its connection dropped, against an uninterrupted session."""

from __future__ import annotations

import asyncio

import pytest
from conftest import INIT_BOX

import bevtrack_client as bt
from bevtrack_client import AsyncClient, Client


def reference(server, frames, session_id):
    with Client(server.grpc) as c:
        with c.session(INIT_BOX, frames[0], session_id=session_id, seed=5) as s:
            return [s.track(p).box for p in frames[1:]]


def test_a_session_resumes_after_its_connection_dropped(server, proxy, frames):
    expected = reference(server, frames, "resume-ref")
    with Client(proxy.addr) as client:
        session = client.session(INIT_BOX, frames[0], session_id="resume-1", seed=5)
        boxes = [session.track(p).box for p in frames[1:4]]
        proxy.drop()
        with pytest.raises(bt.UnavailableError):
            session.track(frames[4])
        last = session.resume()
        assert (last.seq, last.box) == (3, boxes[-1])
        with session:
            boxes += [session.track(p).box for p in frames[4:]]
        assert "resume-1" not in [s.session_id for s in client.list_sessions()]
    assert boxes == expected


def test_another_client_resumes_by_id(server, proxy, frames):
    expected = reference(server, frames, "resume-ref-2")
    with Client(proxy.addr) as client:
        session = client.session(INIT_BOX, frames[0], session_id="resume-2", seed=5)
        boxes = [session.track(p).box for p in frames[1:3]]
        proxy.drop()
        with Client(server.grpc) as other, other.resume("resume-2") as resumed:
            assert (resumed.last.seq, resumed.last.box) == (2, boxes[-1])
            boxes += [resumed.track(p).box for p in frames[3:]]
    assert boxes == expected


def test_async_resume(server, proxy, frames):
    expected = reference(server, frames, "resume-ref-3")

    async def run() -> list:
        async with AsyncClient(proxy.addr) as client:
            s = await client.session(INIT_BOX, frames[0], session_id="resume-3", seed=5)
            boxes = [(await s.track(p)).box for p in frames[1:4]]
            proxy.drop()
            with pytest.raises(bt.UnavailableError):
                await s.track(frames[4])
            assert (await s.resume()).seq == 3
            async with s:
                boxes += [(await s.track(p)).box for p in frames[4:]]
            return boxes

    assert asyncio.run(run()) == expected


def test_leaving_a_session_whose_stream_dropped_closes_it_by_id(server, proxy, frames):
    with Client(proxy.addr) as client:
        with client.session(INIT_BOX, frames[0], session_id="resume-4") as session:
            session.track(frames[1])
            proxy.drop()
            with pytest.raises(bt.UnavailableError):
                session.track(frames[2])
            assert client.get_session("resume-4").last_seq == 1
        assert "resume-4" not in [s.session_id for s in client.list_sessions()]


def test_a_track_whose_caller_gave_up_is_sent_again_and_replayed(strict_server, frames):
    """A timeout around `track` leaves the answer on the stream; the next call drops it, and
    the same frame sent again gets the server's replay of the answer."""

    async def run() -> tuple:
        async with AsyncClient(strict_server.grpc) as client:
            slow = await client.session(INIT_BOX, frames[0], search="exhaustive", candidates=4096)
            async with slow:
                with pytest.raises(asyncio.TimeoutError):
                    await asyncio.wait_for(slow.track(frames[1]), 0.05)
                again = await slow.track(frames[1])
                info = await client.get_session(slow.id)
                after = await slow.track(frames[2])
                return again, info, after

    again, info, after = asyncio.run(run())
    assert again.seq == 1 and info.frames == 1 and after.seq == 2
    assert again.box == info.last_box
