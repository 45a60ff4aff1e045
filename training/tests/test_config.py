from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from bevtrack_train.config import DEFAULT_CONFIG_PATH, ConfigError, load_config


def test_repository_config_has_paper_layout(config):
    assert config.bev.channels == 3
    assert config.rpn.score_size == 17 and config.rpn.anchor_count == 5
    yaws = config.rpn.anchor_yaws_rad()
    assert math.isclose(math.degrees(yaws[0]), -config.rpn.anchor_yaw_half_range_deg)
    assert math.isclose(math.degrees(yaws[-1]), config.rpn.anchor_yaw_half_range_deg)
    assert config.splits.test == (19, 20)
    assert config.train.optim("paper").lambda_comp == pytest.approx(1e-6)
    # The backbone's features (22 search, 6 model) give the score map: 22 − 6 + 1 = 17.
    assert (
        config.bev.search_size_px - config.bev.model_size_px
    ) // config.rpn.stride_px + 1 == config.rpn.score_size


def test_missing_key_is_named(tmp_path: Path):
    text = DEFAULT_CONFIG_PATH.read_text().replace("density_log_norm = 16.0\n", "")
    p = tmp_path / "c.toml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=r"c\.toml.*\[bev\] density_log_norm"):
        load_config(p)


def test_unknown_training_config_is_rejected(config):
    with pytest.raises(ConfigError, match="unknown training config 'nope'"):
        config.train.optim("nope")


def test_even_raster_size_is_rejected(tmp_path: Path):
    text = DEFAULT_CONFIG_PATH.read_text().replace("model_size_px = 63", "model_size_px = 64")
    p = tmp_path / "c.toml"
    p.write_text(text)
    with pytest.raises(ConfigError, match="odd"):
        load_config(p)


def test_class_overrides_replace_their_keys_only(config):
    van = load_config(None, "Van")
    assert van.object_class == "Van"
    assert van.bev.search_extent_m != config.bev.search_extent_m
    assert van.bev.search_size_px == config.bev.search_size_px
    assert van.rpn == config.rpn
    assert load_config(None, "Car").bev == config.bev
    # The snapshot a model set's manifest records is the merged one.
    assert van.snapshot()["bev"]["search_extent_m"] == van.bev.search_extent_m


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ("[classes.Truck.bev]\nsearch_extent_m = 9.0\n", "unknown class"),
        ("[classes.Car.tracker]\ncrop_scale = 1.5\n", "may override only"),
        ("[classes.Car.bev]\nsearch_extent = 9.0\n", r"\[bev\] has no such key"),
    ],
)
def test_bad_class_tables_are_named(tmp_path: Path, table: str, message: str):
    p = tmp_path / "c.toml"
    p.write_text(DEFAULT_CONFIG_PATH.read_text() + "\n" + table)
    with pytest.raises(ConfigError, match=message):
        load_config(p)


def test_unknown_class_is_refused():
    with pytest.raises(ConfigError, match="unknown object class 'Tram'"):
        load_config(None, "Tram")


def test_class_stats_reads_motion_and_the_class_raster(tiny_root: Path):
    from bevtrack_train.class_stats import class_rows
    from bevtrack_train.kitti import Dataset

    ds = Dataset(tiny_root, apply_rect=True)
    car = class_rows(ds, [0, 1], "Car")
    tracklets = ds.tracklets([0, 1], "Car")
    assert car["boxes"] == sum(len(t.frames) for t in tracklets)
    steps = [
        math.hypot(b.box.x - a.box.x, b.box.y - a.box.y)
        for t in tracklets
        for a, b in zip(t.frames, t.frames[1:], strict=False)
    ]
    assert car["motion_p50"] == pytest.approx(float(np.median(steps)))
    cfg = load_config(None, "Car")
    assert car["model_extent_m"] == pytest.approx(cfg.bev.cell_m * cfg.bev.model_size_px)
    # No pedestrians in the fixture: no row rather than a row of zeros.
    assert class_rows(ds, [0, 1], "Pedestrian") == {}
