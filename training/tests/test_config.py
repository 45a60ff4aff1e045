from __future__ import annotations

import math
from pathlib import Path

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
