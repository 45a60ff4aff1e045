"""The label statistics the per-class settings of configs/bevtrack.toml follow (docs/classes.md).

    python -m bevtrack_train.class_stats --data DIR --split train

Per class: frame-to-frame centre motion in the sensor frame (what a search area must cover, the
ego's own motion included), box sizes, and the share of boxes whose crop fits the model raster
of the class's settings.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from .config import OBJECT_CLASSES, load_config
from .kitti import Dataset


def class_rows(ds: Dataset, scenes: list[int], cls: str) -> dict[str, float]:
    cfg = load_config(None, cls)
    motion: list[float] = []
    sizes: list[tuple[float, float, float]] = []
    for t in ds.tracklets(scenes, cls):
        for a, b in zip(t.frames, t.frames[1:], strict=False):
            if b.frame == a.frame + 1:
                motion.append(math.hypot(b.box.x - a.box.x, b.box.y - a.box.y))
        sizes.extend((f.box.l, f.box.w, f.box.h) for f in t.frames)
    if not sizes:
        return {}
    m, s = np.asarray(motion or [0.0]), np.asarray(sizes)
    model_extent = cfg.bev.cell_m * cfg.bev.model_size_px
    anchor_reach = cfg.bev.cell_m * cfg.rpn.stride_px * (cfg.rpn.score_size // 2)
    return {
        "boxes": float(len(s)),
        "motion_p50": float(np.percentile(m, 50)),
        "motion_p99": float(np.percentile(m, 99)),
        "length_p50": float(np.median(s[:, 0])),
        "length_p95": float(np.percentile(s[:, 0], 95)),
        "width_p50": float(np.median(s[:, 1])),
        "height_p50": float(np.median(s[:, 2])),
        "cell_cm": cfg.bev.cell_m * 100.0,
        "model_extent_m": model_extent,
        "anchor_reach_m": anchor_reach,
        "crop_fits": float(np.mean(cfg.tracker.crop_scale * s[:, 0] <= model_extent)),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--data", type=Path, required=True, help="KITTI-format root (holds training/)")
    ap.add_argument("--split", default="train")
    a = ap.parse_args(argv)
    ds = Dataset(a.data, apply_rect=True)
    scenes = load_config().splits.scenes(a.split, ds.scenes)
    print(
        "| class | boxes | motion p50 / p99 (m) | length p50 / p95 (m) | width, height p50 (m) "
        "| pixel (cm) | model raster (m) | anchor reach ± (m) | 1.25× crop fits |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for cls in OBJECT_CLASSES:
        r = class_rows(ds, scenes, cls)
        if not r:
            continue
        print(
            f"| {cls} | {r['boxes']:.0f} | {r['motion_p50']:.2f} / {r['motion_p99']:.2f} "
            f"| {r['length_p50']:.2f} / {r['length_p95']:.2f} "
            f"| {r['width_p50']:.2f}, {r['height_p50']:.2f} | {r['cell_cm']:.1f} "
            f"| {r['model_extent_m']:.2f} | {r['anchor_reach_m']:.2f} "
            f"| {100 * r['crop_fits']:.0f} % |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
