"""The stored Rust/Python parity fixture must equal the current Python output: a change to the
rasteriser (or to [bev]) without `python -m bevtrack_train.parity` fails here, and the Rust side
is held to the same file by tests/learned/bev_parity.rs."""

from __future__ import annotations

import json

import numpy as np

from bevtrack_train.bev import model_bev, search_bev
from bevtrack_train.geometry import Box
from bevtrack_train.parity import (
    CLASS_FIXTURE_PATH,
    FIXTURE_PATH,
    build_class_fixture,
    build_fixture,
)


def test_fixture_equals_current_python_output(config):
    stored = json.loads(FIXTURE_PATH.read_text())
    fresh = json.loads(json.dumps(build_fixture(config.bev, config.tracker.crop_scale)))
    assert stored["bev"] == fresh["bev"], "[bev] changed: regenerate the parity fixture"
    assert [c["name"] for c in stored["cases"]] == [c["name"] for c in fresh["cases"]]
    for s, f in zip(stored["cases"], fresh["cases"], strict=True):
        assert s == f, f"case {s['name']} differs: run python -m bevtrack_train.parity"
    assert stored["crops"] == fresh["crops"], "crop cases differ: regenerate the parity fixture"


def test_fixture_is_small_and_exercises_every_channel(config):
    assert FIXTURE_PATH.stat().st_size < 2_000_000
    stored = json.loads(FIXTURE_PATH.read_text())
    for case in stored["cases"]:
        c, s, _ = case["expected"]["shape"]
        assert c == config.bev.channels
        if not case["points"]:
            continue
        channel = np.array(case["expected"]["index"]) // (s * s)
        assert set(channel.tolist()) == set(range(c)), case["name"]


def test_stored_expectations_decode_to_the_rasters(config):
    # Replays the stored inputs through the rasteriser, as the Rust test does.
    stored = json.loads(FIXTURE_PATH.read_text())
    for case in stored["cases"]:
        pts = np.array(case["points"], dtype=np.float32).reshape(-1, 3)
        if case["kind"] == "search":
            got = search_bev(pts, Box.from_array(case["reference"]), config.bev)
        else:
            got = model_bev(pts, config.bev)
        want = np.zeros(case["expected"]["shape"], dtype=np.float32).reshape(-1)
        want[case["expected"]["index"]] = np.array(case["expected"]["value"], dtype=np.float32)
        np.testing.assert_array_equal(got.reshape(-1), want, err_msg=case["name"])


def test_class_fixture_equals_current_python_merge():
    stored = json.loads(CLASS_FIXTURE_PATH.read_text())
    fresh = json.loads(json.dumps(build_class_fixture()))
    assert stored == fresh, "a class override changed: run python -m bevtrack_train.parity"
    # The fixture is only a check if some class differs from the base.
    assert any(stored[c]["bev"] != stored["Car"]["bev"] for c in stored)
