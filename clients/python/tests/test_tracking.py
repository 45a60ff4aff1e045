"""Tracking through the client against the server's own REST API, and async against sync."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest
from conftest import INIT_BOX, Server, packed_json

from bevtrack_client import AsyncClient, Box, Client, InvalidArgumentError, TrackResult

SETTINGS = {"search": "kalman", "candidates": 24, "aggregation": "first-and-previous"}


def track_grpc(server: Server, frames: list[np.ndarray], session_id: str) -> list[TrackResult]:
    with (
        Client(server.grpc) as client,
        client.session(
            INIT_BOX, frames[0], "Car", session_id=session_id, seed=11, top_k=3, **SETTINGS
        ) as session,
    ):
        assert session.start.seq == 0 and session.start.score == 1.0
        assert session.start.box == Box.of(INIT_BOX)
        return [session.track(p, timestamp_us=100_000 * i) for i, p in enumerate(frames[1:], 1)]


def track_rest(server: Server, frames: list[np.ndarray], session_id: str) -> list[dict]:
    box = dict(zip("x y z l w h yaw".split(), INIT_BOX, strict=True))
    start = {"session_id": session_id, "object_class": "Car", "init_box": box, "seed": 11}
    start |= {**SETTINGS, "init_points": packed_json(frames[0])}
    server.rest("POST", "/v1/sessions", start)
    answers = []
    for seq, points in enumerate(frames[1:], 1):
        body = {"seq": seq, "points": packed_json(points), "top_k": 3}
        answers.append(server.rest("POST", f"/v1/sessions/{session_id}/frames", body))
    server.rest("DELETE", f"/v1/sessions/{session_id}", None)
    return answers


def test_grpc_boxes_equal_the_rest_answers_for_the_same_frames(server, frames):
    results = track_grpc(server, frames, "py-grpc")
    answers = track_rest(server, frames, "py-rest")
    assert [r.seq for r in results] == list(range(1, len(frames)))
    for r, a in zip(results, answers, strict=True):
        assert r.box == Box(**a["box"]), f"seq {r.seq}"
        assert np.float32(r.score) == np.float32(a["score"])
        assert [c.box for c in r.candidates] == [Box(**c["box"]) for c in a["candidates"]]
        assert len(r.candidates) == 3 and r.num_candidates == 24
        assert r.timing.total_us >= r.timing.inference_us > 0
        # The state and confidence come through both transports alike (this server's model
        # directory has no calibration for these settings: TRACKING, no confidence).
        assert (r.state, r.confidence) == (a["state"], a["confidence"]) == ("TRACKING", None)
    # The car drives +0.6 m a frame: a tracker that follows it ends well past the start.
    assert results[-1].box.x > INIT_BOX[0] + 2.0


async def track_async(server: Server, frames: list[np.ndarray], session_id: str) -> list:
    async with AsyncClient(server.grpc) as client:
        session = await client.session(
            INIT_BOX, frames[0], "Car", session_id=session_id, seed=11, top_k=3, **SETTINGS
        )
        async with session:
            return [
                await session.track(p, timestamp_us=100_000 * i)
                for i, p in enumerate(frames[1:], 1)
            ]


def test_async_results_equal_sync_results(server, frames):
    sync = track_grpc(server, frames, "py-sync")
    asynchronous = asyncio.run(track_async(server, frames, "py-async"))
    strip = [(r.seq, r.timestamp_us, r.box, r.score, r.candidates) for r in sync]
    assert strip == [(r.seq, r.timestamp_us, r.box, r.score, r.candidates) for r in asynchronous]


def test_closing_a_session_removes_it_from_the_server(server, frames):
    with Client(server.grpc) as client:
        with client.session(INIT_BOX, frames[0], session_id="py-closed") as session:
            session.track(frames[1])
            info = client.get_session("py-closed")
            assert (info.last_seq, info.frames, info.object_class) == (1, 1, "Car")
        assert "py-closed" not in [s.session_id for s in client.list_sessions()]


def test_a_server_issued_id_is_reported(server, frames):
    with Client(f"http://{server.grpc}") as client, client.session(INIT_BOX, frames[0]) as s:
        assert len(s.id) == 32 and s.track(frames[1]).session_id == s.id


def boxes_one_at_a_time(server: Server, frames: list[np.ndarray], session_id: str) -> list[Box]:
    with (
        Client(server.grpc) as client,
        client.session(INIT_BOX, frames[0], "Car", session_id=session_id, seed=5, **SETTINGS) as s,
    ):
        return [s.track(p).box for p in frames[1:]]


def test_track_all_sends_ahead_and_equals_one_frame_at_a_time(server, frames):
    expected = boxes_one_at_a_time(server, frames, "py-one-by-one")
    with Client(server.grpc) as client:
        for pipeline in (1, 2, 3):
            with client.session(
                INIT_BOX, frames[0], "Car", session_id=f"py-ahead-{pipeline}", seed=5, **SETTINGS
            ) as s:
                results = list(s.track_all(frames[1:], pipeline=pipeline))
                assert [r.seq for r in results] == list(range(1, len(frames)))
                assert [r.box for r in results] == expected, f"pipeline {pipeline}"
                assert s.last.seq == len(frames) - 1


def test_a_refused_frame_in_track_all_raises_and_the_session_goes_on(server, frames):
    expected = boxes_one_at_a_time(server, frames, "py-one-by-one-2")
    bad = frames[3].copy()
    bad[5, 2] = np.nan
    sent = [*frames[1:3], bad, *frames[4:]]
    with (
        Client(server.grpc) as client,
        client.session(
            INIT_BOX, frames[0], "Car", session_id="py-ahead-bad", seed=5, **SETTINGS
        ) as s,
    ):
        got = []
        with pytest.raises(InvalidArgumentError, match="non-finite z"):
            for r in s.track_all(sent, pipeline=2):
                got.append(r.box)
        assert got == expected[:2] and s.last.seq == 2 and s.next_seq == 3
        # The frame sent after the refused one was refused too; its answer is dropped here.
        assert [r.box for r in s.track_all(frames[3:])] == expected[2:]


def test_async_track_all_equals_sync(server, frames):
    expected = boxes_one_at_a_time(server, frames, "py-one-by-one-3")

    async def live_source():
        for p in frames[1:]:
            await asyncio.sleep(0)
            yield p

    async def run() -> tuple[list[Box], list[Box]]:
        async with AsyncClient(server.grpc) as client:
            boxes = []
            for source in (frames[1:], live_source()):
                s = await client.session(INIT_BOX, frames[0], "Car", seed=5, **SETTINGS)
                async with s:
                    boxes.append([r.box async for r in s.track_all(source, pipeline=2)])
            return boxes[0], boxes[1]

    listed, live = asyncio.run(run())
    assert listed == expected and live == expected
