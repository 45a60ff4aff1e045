from __future__ import annotations

from pathlib import Path

import pytest

from bevtrack_train.config import Config, load_config
from bevtrack_train.synthetic import write_dataset


@pytest.fixture(scope="session")
def config() -> Config:
    return load_config()


@pytest.fixture(scope="session")
def tiny_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("kitti")
    write_dataset(root, [0, 1, 17], frames=6, cars=2, seed=3)
    return root
