"""Multi-target sessions through the client: each target tracks as its own session would,
targets join, sit frames out and leave, and a target's own problem stays on its line."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest
from conftest import INIT_BOX, Server

from bevtrack_client import (
    AlreadyExistsError,
    AsyncClient,
    Client,
    InvalidArgumentError,
    NotFoundError,
    Target,
)

SETTINGS = {"search": "kalman", "candidates": 24}
#: A second car's box, 12 m to the side of the first (its points are added to each frame).
SIDE = 12.0


def two_cars(frames: list[np.ndarray]) -> list[np.ndarray]:
    """Each frame with a copy of its car shifted sideways: two objects, one stream of frames."""
    out = []
    for f in frames:
        other = f.copy()
        other[:, 1] += SIDE
        out.append(np.ascontiguousarray(np.vstack([f, other]), dtype=np.float32))
    return out


def side_box() -> tuple[float, ...]:
    x, y, *rest = INIT_BOX
    return (x, y + SIDE, *rest)


def solo(server: Server, box, frames: list[np.ndarray], seed: int) -> list:
    with (
        Client(server.grpc) as client,
        client.session(box, frames[0], "Car", seed=seed, **SETTINGS) as s,
    ):
        return [s.track(f).box for f in frames[1:]]


def test_each_target_tracks_like_its_own_session(server, frames):
    scene = two_cars(frames)
    expect_a = solo(server, INIT_BOX, scene, 3)
    expect_b = solo(server, side_box(), scene, 4)
    # b joins on frame 2, so its own session starts there.
    expect_late = solo(server, side_box(), scene[2:], 5)
    with Client(server.grpc) as client:
        start = [Target("a", INIT_BOX, "Car", seed=3), Target("b", side_box(), "Car", seed=4)]
        with client.multi_session(scene[0], start, session_id="py-multi", **SETTINGS) as s:
            assert [t.target_id for t in s.start.targets] == ["a", "b"]
            assert all(t.joined for t in s.start.targets)
            for i, frame in enumerate(scene[1:], 1):
                add = [Target("late", side_box(), "Car", seed=5)] if i == 2 else []
                r = s.track(frame, add=add)
                assert r.seq == i
                assert r["a"].box == expect_a[i - 1], f"frame {i}: a"
                assert r["b"].box == expect_b[i - 1], f"frame {i}: b"
                if i == 2:
                    assert r["late"].joined and r["late"].box is not None
                elif i > 2:
                    assert r["late"].box == expect_late[i - 3], f"frame {i}: late"
            info = client.get_session("py-multi")
            assert info.last_seq == len(scene) - 1
        assert "py-multi" not in [x.session_id for x in client.list_sessions()]


def test_changes_answer_per_target_and_the_frame_applies(server, frames):
    scene = two_cars(frames)
    with Client(server.grpc) as client, client.multi_session(scene[0], **SETTINGS) as s:
        assert s.start.targets == ()
        r = s.track(scene[1], add=[Target("a", INIT_BOX), Target("b", side_box())])
        assert [t.joined for t in r.targets] == [True, True]
        r = s.track(scene[2], add=[Target("a", INIT_BOX)], drop=["nobody"], hold=["b"])
        errors = r.errors()
        assert [(i, type(e)) for i, e in errors] == [
            ("nobody", NotFoundError),
            ("a", AlreadyExistsError),
        ]
        assert r.boxes().keys() == {"a"}, "b sat the frame out"
        r = s.track(scene[3], drop=["a"])
        assert [t.target_id for t in r.targets] == ["b"]
        # A bad target id refuses the frame whole; the session stays at its seq.
        with pytest.raises(InvalidArgumentError, match="drop_targets"):
            s.track(scene[4], drop=["has space"])
        assert s.track(scene[4]).seq == 4


async def track_async(server: Server, scene: list[np.ndarray]) -> list[dict]:
    async with AsyncClient(server.grpc) as client:
        start = [Target("a", INIT_BOX, "Car", seed=3), Target("b", side_box(), "Car", seed=4)]
        session = await client.multi_session(scene[0], start, **SETTINGS)
        async with session:
            return [(await session.track(f)).boxes() for f in scene[1:]]


def test_async_multi_sessions_equal_sync_ones(server, frames):
    scene = two_cars(frames)
    with Client(server.grpc) as client:
        start = [Target("a", INIT_BOX, "Car", seed=3), Target("b", side_box(), "Car", seed=4)]
        with client.multi_session(scene[0], start, **SETTINGS) as s:
            sync = [s.track(f).boxes() for f in scene[1:]]
    assert asyncio.run(track_async(server, scene)) == sync
