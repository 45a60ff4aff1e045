"""The project configuration `configs/bevtrack.toml`: the one definition of every numeric fact.

Nothing numeric about BEV rasters, anchors, point counts or losses is written in this package;
it is read from here.
"""

from __future__ import annotations

import copy
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

REPO_ROOT = Path(__file__).resolve().parents[2]
DEFAULT_CONFIG_PATH = REPO_ROOT / "configs" / "bevtrack.toml"

# The tracked classes (docs/protocol.md) and the sections a `[classes.<Class>.<section>]` table
# may override (the learned tracker's; [tracker] is the paper's for every class); the Rust crate
# merges the same tables the same way (src/config.rs).
OBJECT_CLASSES = ("Car", "Van", "Pedestrian", "Cyclist")
CLASS_SECTIONS = ("bev", "rpn", "siamese3d", "train")


class ConfigError(ValueError):
    """A missing or malformed configuration key; the message names the file and key."""


def _get(table: dict[str, Any], key: str, origin: str, section: str) -> Any:
    if key not in table:
        raise ConfigError(f"{origin}: missing key [{section}] {key}")
    return table[key]


@dataclass(frozen=True)
class Splits:
    train: tuple[int, ...]
    val: tuple[int, ...]
    test: tuple[int, ...]

    def scenes(self, split: str, all_scenes: list[int]) -> list[int]:
        """Scenes of a named split; any other name means every scene (docs/protocol.md#splits)."""
        if split == "train":
            return list(self.train)
        if split in ("val", "valid"):
            return list(self.val)
        if split == "test":
            return list(self.test)
        return list(all_scenes)


@dataclass(frozen=True)
class BevConfig:
    vertical_slices: int
    z_min_m: float
    z_max_m: float
    search_size_px: int
    search_extent_m: float
    model_size_px: int
    density_log_norm: float

    @property
    def channels(self) -> int:
        return self.vertical_slices + 2

    @property
    def cell_m(self) -> float:
        """Pixel size shared by the search and the model rasters."""
        return self.search_extent_m / self.search_size_px


@dataclass(frozen=True)
class RpnConfig:
    stride_px: int
    score_size: int
    anchor_count: int
    anchor_yaw_half_range_deg: float
    samples_per_frame: int
    positives: int
    partials: int
    positive_iou: float
    window_influence: float
    candidates: int
    nms_radius_m: float

    def anchor_yaws_rad(self) -> list[float]:
        k = self.anchor_count
        h = self.anchor_yaw_half_range_deg
        if k == 1:
            return [0.0]
        return [math.radians(-h + 2.0 * h * i / (k - 1)) for i in range(k)]


@dataclass(frozen=True)
class Siamese3dConfig:
    points: int
    encoder_widths: tuple[int, ...]
    decoder_hidden: int
    target_sigma: float
    target_yaw_scale_deg: float


@dataclass(frozen=True)
class OptimConfig:
    name: str
    optimizer: str
    lr: float
    momentum: float
    weight_decay: float
    lambda_cls: float
    lambda_reg: float
    lambda_tr: float
    lambda_comp: float
    plateau_factor: float
    plateau_patience: int
    lambda_rank: float
    rank_temperature: float
    rank_sharpen: float


@dataclass(frozen=True)
class TrainConfig:
    search_offset_std: tuple[float, float, float]
    jitter_candidates: int
    jitter_std: tuple[float, float, float]
    min_points: int
    template_frames: int
    apply_rect: bool
    seed: int
    batch_size: int
    epochs: int
    steps_per_epoch: int
    val_steps: int
    width: float
    default_config: str
    configs: dict[str, OptimConfig]

    def optim(self, name: str | None = None) -> OptimConfig:
        key = name or self.default_config
        if key not in self.configs:
            raise ConfigError(
                f"unknown training config '{key}' (known: {', '.join(sorted(self.configs))})"
            )
        return self.configs[key]


@dataclass(frozen=True)
class TrackerSubset:
    """The [tracker] keys the learned tracker shares with the classical one."""

    crop_scale: float
    model_max_points: int


@dataclass(frozen=True)
class Config:
    origin: str
    raw: dict[str, Any]
    # The class whose `[classes.<Class>]` overrides are merged in (None: the base sections).
    object_class: str | None
    splits: Splits
    tracker: TrackerSubset
    bev: BevConfig
    rpn: RpnConfig
    siamese3d: Siamese3dConfig
    train: TrainConfig

    def snapshot(self) -> dict[str, Any]:
        """The sections a trained model depends on, for its manifest."""
        return {
            k: copy.deepcopy(self.raw[k]) for k in ("splits", "bev", "rpn", "siamese3d", "train")
        } | {
            "tracker": {
                "crop_scale": self.tracker.crop_scale,
                "model_max_points": self.tracker.model_max_points,
            }
        }


def _section(raw: dict[str, Any], name: str, origin: str) -> dict[str, Any]:
    sec = raw.get(name)
    if not isinstance(sec, dict):
        raise ConfigError(f"{origin}: missing section [{name}]")
    return sec


def _build(cls: type, table: dict[str, Any], origin: str, section: str, **override: Any) -> Any:
    fields = [f for f in cls.__dataclass_fields__ if f not in override]
    values: dict[str, Any] = {}
    for f in fields:
        v = _get(table, f, origin, section)
        if isinstance(v, list):
            v = tuple(v)
        values[f] = v
    return cls(**values, **override)


def _validate(c: Config) -> None:
    b, r = c.bev, c.rpn
    problems = []
    if b.search_size_px % 2 != 1 or b.model_size_px % 2 != 1:
        problems.append("[bev] raster sizes must be odd so the reference centre is a pixel centre")
    if not b.z_max_m > b.z_min_m:
        problems.append("[bev] z_max_m must exceed z_min_m")
    if b.vertical_slices < 1:
        problems.append("[bev] vertical_slices must be >= 1")
    if r.positives + r.partials > r.samples_per_frame:
        problems.append("[rpn] positives + partials exceed samples_per_frame")
    if r.score_size % 2 != 1:
        problems.append("[rpn] score_size must be odd (anchor 0 offset at the centre)")
    if problems:
        raise ConfigError(f"{c.origin}: " + "; ".join(problems))


def merge_class(raw: dict[str, Any], object_class: str | None, origin: str) -> dict[str, Any]:
    """`raw` with `[classes.<object_class>.<section>]` keys put over `[<section>]`'s.

    An override names a key its section already has (a misspelt key would otherwise be ignored),
    and only the sections in CLASS_SECTIONS; every class table is checked, not only the one asked.
    """
    classes = raw.get("classes", {})
    if not isinstance(classes, dict):
        raise ConfigError(f"{origin}: [classes] must be a table of class tables")
    for name, sections in classes.items():
        if name not in OBJECT_CLASSES:
            raise ConfigError(
                f"{origin}: [classes.{name}]: unknown class (known: {', '.join(OBJECT_CLASSES)})"
            )
        for section, keys in sections.items():
            where = f"[classes.{name}.{section}]"
            if section not in CLASS_SECTIONS or not isinstance(keys, dict):
                raise ConfigError(
                    f"{origin}: {where}: a class may override only {', '.join(CLASS_SECTIONS)}"
                )
            base = _section(raw, section, origin)
            for key in keys:
                if key not in base:
                    raise ConfigError(f"{origin}: {where} {key}: [{section}] has no such key")
    if object_class is None:
        return raw
    if object_class not in OBJECT_CLASSES:
        raise ConfigError(
            f"unknown object class '{object_class}' (known: {', '.join(OBJECT_CLASSES)})"
        )
    merged = copy.deepcopy(raw)
    for section, keys in classes.get(object_class, {}).items():
        merged[section] |= copy.deepcopy(keys)
    return merged


def load_config(path: Path | str | None = None, object_class: str | None = None) -> Config:
    """Reads and validates the configuration (default: the repository's configs/bevtrack.toml),
    with `object_class`'s `[classes.<Class>]` overrides merged in when one is given."""
    p = Path(path) if path is not None else DEFAULT_CONFIG_PATH
    origin = str(p)
    try:
        with open(p, "rb") as f:
            raw = tomllib.load(f)
    except FileNotFoundError as e:
        raise ConfigError(f"{origin}: configuration file not found") from e
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{origin}: {e}") from e
    raw = merge_class(raw, object_class, origin)
    sp = _section(raw, "splits", origin)
    splits = Splits(*(tuple(_get(sp, k, origin, "splits")) for k in ("train", "val", "test")))
    tr = _section(raw, "tracker", origin)
    tracker = TrackerSubset(
        crop_scale=float(_get(tr, "crop_scale", origin, "tracker")),
        model_max_points=int(_get(tr, "model_max_points", origin, "tracker")),
    )
    train_raw = _section(raw, "train", origin)
    configs_raw = train_raw.get("configs")
    if not isinstance(configs_raw, dict) or not configs_raw:
        raise ConfigError(f"{origin}: missing [train.configs.*] tables")
    configs = {
        name: _build(OptimConfig, t, origin, f"train.configs.{name}", name=name)
        for name, t in configs_raw.items()
    }
    cfg = Config(
        origin=origin,
        raw=raw,
        object_class=object_class,
        splits=splits,
        tracker=tracker,
        bev=_build(BevConfig, _section(raw, "bev", origin), origin, "bev"),
        rpn=_build(RpnConfig, _section(raw, "rpn", origin), origin, "rpn"),
        siamese3d=_build(Siamese3dConfig, _section(raw, "siamese3d", origin), origin, "siamese3d"),
        train=_build(TrainConfig, train_raw, origin, "train", configs=configs),
    )
    _validate(cfg)
    cfg.train.optim()
    return cfg
