"""Cross-language parity fixture: `python -m bevtrack_train.parity` writes
tests/fixtures/bev_cases.json, which `tests/learned/bev_parity.rs` (Rust) replays and
`training/tests/test_parity.py` regenerates, so a change to either side without regenerating
fails CI. numpy only.

Each case holds seeded inputs (float32 points stored as the exact float64 value of each
float32, boxes as float64) and the expected rasters as sparse (flat index, value) non-zeros of
the (C, S, S) tensor. The inputs stress the definition: points next to pixel edges (the float32
values either side of lo + k·cell), exactly at z_min / z_max, far outside, NaN-free random
clutter, and a car-like surface cloud, under several reference boxes with yaw.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from .bev import model_bev, search_bev
from .config import CLASS_SECTIONS, OBJECT_CLASSES, REPO_ROOT, BevConfig, load_config
from .geometry import Box
from .shapes import crop_canonical
from .synthetic import box_surface_points

FIXTURE_PATH = REPO_ROOT / "tests" / "fixtures" / "bev_cases.json"
# Every class's merged learned sections, replayed against the Rust merge by
# tests/learned/bev_parity.rs.
CLASS_FIXTURE_PATH = REPO_ROOT / "tests" / "fixtures" / "class_configs.json"
SEED = 20191209


def _edge_points(cfg: BevConfig, size: int, rng: np.random.Generator) -> np.ndarray:
    """Canonical float32 points on both sides of pixel edges and on the vertical bounds."""
    cell = cfg.cell_m
    lo = -0.5 * size * cell
    k = rng.integers(0, size + 1, 40)
    edges = (lo + k * cell).astype(np.float32)
    near = np.concatenate(
        [edges, np.nextafter(edges, np.float32(np.inf)), np.nextafter(edges, np.float32(-np.inf))]
    )
    n = near.shape[0]
    other = rng.uniform(lo, -lo, n).astype(np.float32)
    z = rng.choice(
        np.array(
            [
                cfg.z_min_m,
                cfg.z_max_m,
                np.nextafter(np.float32(cfg.z_max_m), np.float32(-np.inf)),
                np.nextafter(np.float32(cfg.z_min_m), np.float32(-np.inf)),
                0.0,
                0.5 * (cfg.z_min_m + cfg.z_max_m),
            ],
            dtype=np.float32,
        ),
        n,
    )
    a = np.stack([near, other, z], axis=1)
    b = np.stack([other, near, z], axis=1)
    corners = np.array(
        [[lo, lo, 0.0], [-lo, -lo, 0.0], [0.0, 0.0, 0.0], [lo, -lo, cfg.z_min_m]], dtype=np.float32
    )
    return np.concatenate([a, b, corners]).astype(np.float32)


def _clutter(n: int, half: float, rng: np.random.Generator) -> np.ndarray:
    xy = rng.uniform(-half, half, (n, 2))
    z = rng.uniform(-2.5, 2.5, (n, 1))
    return np.concatenate([xy, z], axis=1)


def _car_scene(rng: np.random.Generator) -> tuple[np.ndarray, Box]:
    car = Box(12.37, -3.41, -0.86, 4.2, 1.75, 1.55, 0.731)
    surface = box_surface_points(car, 80.0, rng)
    r = rng.uniform(2.0, 40.0, 4000)
    t = rng.uniform(-math.pi, math.pi, 4000)
    ground = np.stack([r * np.cos(t), r * np.sin(t), rng.normal(-1.73, 0.02, 4000)], axis=1)
    return np.concatenate([surface, ground]), car


def _f32_list(a: np.ndarray) -> list[list[float]]:
    return [[float(v) for v in row] for row in np.asarray(a, dtype=np.float32)[:, :3]]


def _sparse(t: np.ndarray) -> dict[str, Any]:
    flat = t.reshape(-1)
    idx = np.flatnonzero(flat)
    return {
        "shape": list(t.shape),
        "index": [int(i) for i in idx],
        "value": [float(v) for v in flat[idx]],
    }


def _inputs(cfg: BevConfig) -> list[dict[str, Any]]:
    """The cases' inputs: name, frame points (velodyne) + reference box, or canonical model."""
    rng = np.random.default_rng(SEED)
    cases: list[dict[str, Any]] = []
    s = cfg.search_size_px
    # Axis-aligned reference at the origin: canonical = velodyne, so edge points stay on edges.
    cases.append(
        {
            "name": "search_edges_identity",
            "reference": [0.0, 0.0, 0.0, 4.0, 1.8, 1.5, 0.0],
            "points": _edge_points(cfg, s, rng),
        }
    )
    # z shifted by an exact binary amount: the vertical bounds stay exact after the subtraction.
    edges = _edge_points(cfg, s, rng)
    edges[:, 2] -= np.float32(0.5)
    cases.append(
        {
            "name": "search_edges_z_shift",
            "reference": [0.0, 0.0, -0.5, 4.0, 1.8, 1.5, 0.0],
            "points": edges,
        }
    )
    for i, yaw in enumerate([0.3, -2.1, math.pi, 1.0e-7]):
        ref = [float(v) for v in rng.uniform(-20, 20, 2)] + [float(rng.uniform(-1.5, 0.0))]
        pts = _clutter(2500, 8.0, rng) + np.array(ref)
        far = rng.uniform(-500, 500, (50, 3)) + np.array([1e3, -1e3, 0.0])
        cases.append(
            {
                "name": f"search_random_yaw_{i}",
                "reference": ref + [3.9, 1.6, 1.5, yaw],
                "points": np.concatenate([pts, far]).astype(np.float32),
            }
        )
    scene, car = _car_scene(rng)
    prev = car.offset(-0.6, 0.25, 0.05, -0.08)
    cases.append(
        {"name": "search_car", "reference": prev.to_array(), "points": scene.astype(np.float32)}
    )
    model = car.to_local(box_surface_points(car, 150.0, rng)).astype(np.float32)
    cases.append({"name": "model_car", "points": model})
    cases.append({"name": "model_edges", "points": _edge_points(cfg, cfg.model_size_px, rng)})
    cases.append({"name": "model_empty", "points": np.zeros((0, 3), dtype=np.float32)})
    return cases


def build_fixture(cfg: BevConfig, crop_scale: float) -> dict[str, Any]:
    cases = []
    for c in _inputs(cfg):
        pts = np.asarray(c["points"], dtype=np.float32).reshape(-1, 3)
        out: dict[str, Any] = {"name": c["name"], "points": _f32_list(pts)}
        if "reference" in c:
            ref = Box.from_array(c["reference"])
            out["kind"] = "search"
            out["reference"] = ref.to_array()
            out["expected"] = _sparse(search_bev(pts, ref, cfg))
        else:
            out["kind"] = "model"
            out["expected"] = _sparse(model_bev(pts, cfg))
        cases.append(out)
    return {
        "generator": "training/bevtrack_train/parity.py",
        "bev": asdict(cfg),
        "cases": cases,
        "crops": _crop_cases(cases, crop_scale),
    }


def _crop_cases(cases: list[dict[str, Any]], scale: float) -> list[dict[str, Any]]:
    """Candidate crop + canonicalisation (`shapes.crop_canonical`) of the car scene's points
    around boxes near the car; the points are those of the `search_car` case."""
    car_case = next(c for c in cases if c["name"] == "search_car")
    pts = np.array(car_case["points"], dtype=np.float32)
    rng = np.random.default_rng(SEED + 1)
    prev = Box.from_array(car_case["reference"])
    out = []
    for i in range(2):
        dx, dy, dyaw = rng.uniform(-0.4, 0.4), rng.uniform(-0.3, 0.3), rng.uniform(-0.2, 0.2)
        b = prev.offset(float(dx), float(dy), 0.0, float(dyaw))
        out.append(
            {
                "name": f"crop_car_{i}",
                "points_of": "search_car",
                "box": b.to_array(),
                "scale": scale,
                "expected": _f32_list(crop_canonical(pts, b, scale)),
            }
        )
    return out


def build_class_fixture() -> dict[str, dict[str, Any]]:
    """Per class, the sections a class may override as that class sees them."""
    out = {}
    for cls in OBJECT_CLASSES:
        raw = load_config(None, cls).raw
        out[cls] = {section: raw[section] for section in CLASS_SECTIONS}
    return out


def write_fixture(path: Path = FIXTURE_PATH) -> dict[str, Any]:
    config = load_config()
    fixture = build_fixture(config.bev, config.tracker.crop_scale)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(fixture, separators=(",", ":")) + "\n")
    CLASS_FIXTURE_PATH.write_text(json.dumps(build_class_fixture(), indent=1) + "\n")
    return fixture


if __name__ == "__main__":
    f = write_fixture()
    print(f"wrote {FIXTURE_PATH} ({len(f['cases'])} cases, {FIXTURE_PATH.stat().st_size} bytes)")
