"""The learned tracker as a Python pipeline would run it: NumPy BEV rasters and crops, the
training package's network in PyTorch eager mode, on the same frames and settings as
`bevtrack bench learned` (which calls this with `--compare-eager` and prints the ratio).

    python -m bevtrack_train.eager --models ../models --data DIR --split test --class Car \
        --frames 200 --threads 2 [--candidates 16]

Each step: search raster around the previous box, model raster of the model point cloud
(aggregation "all", so the template branch runs every frame, as in Rust), the search branch,
the top-C proposals, their crops resampled to [siamese3d] points, one PointNet pass over the
candidates and the model shape, the best cosine similarity, and the model update. The first
frame of each tracklet initialises it (not timed). Prints one JSON line: p50 / p99 / mean in ms
and the frames timed.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from .anchors import make_anchors, top_proposals
from .bev import model_bev, search_bev
from .config import Config, load_config
from .from_onnx import models_class, rebuild
from .geometry import Box
from .kitti import Dataset
from .model import DoubleSiamese
from .shapes import crop_canonical, resample


class EagerTracker:
    """One tracklet at a time: the state a step needs besides the network."""

    def __init__(self, net: DoubleSiamese, cfg: Config, candidates: int):
        self.net, self.cfg, self.candidates = net, cfg, candidates
        self.anchors = make_anchors(cfg.rpn, cfg.bev)
        self.rng = np.random.default_rng(0)
        self.box: Box | None = None
        self.model = np.zeros((0, 3), dtype=np.float32)

    def start(self, points: np.ndarray, box: Box) -> None:
        self.box = box
        self.model = crop_canonical(points, box, self.cfg.tracker.crop_scale)[:, :3]

    @torch.no_grad()
    def step(self, points: np.ndarray) -> Box:
        assert self.box is not None, "start() first"
        cfg, ref = self.cfg, self.box
        search = torch.from_numpy(search_bev(points, ref, cfg.bev))[None]
        template = torch.from_numpy(model_bev(self.model, cfg.bev))[None]
        cls, reg = self.net.rpn(template, search)
        prob = torch.sigmoid(cls)[0].numpy()
        _, canon = top_proposals(
            prob, reg[0].numpy(), self.anchors, cfg.rpn, ref.l, ref.w, self.candidates
        )
        boxes = [ref.offset(float(x), float(y), 0.0, float(yaw)) for x, y, yaw in canon]
        n = cfg.siamese3d.points
        # Candidates lie within the search area: crop them from its points, not the frame's.
        half = 0.5 * cfg.bev.search_extent_m + max(ref.l, ref.w)
        near = points[np.abs(ref.to_local(points[:, :3])[:, :2]).max(axis=1) <= half]
        crops = [crop_canonical(near, b, cfg.tracker.crop_scale) for b in boxes]
        shapes = np.stack([resample(c, n, self.rng) for c in crops + [self.model]])
        z = self.net.siamese3d.encoder(torch.from_numpy(shapes))
        best = int(F.cosine_similarity(z[:-1], z[-1:], dim=1).argmax())
        self.box = boxes[best]
        self.model = np.concatenate([self.model, crops[best][:, :3]])
        cap = cfg.tracker.model_max_points
        if len(self.model) > cap:
            self.model = self.model[self.rng.choice(len(self.model), cap, replace=False)]
        return self.box


def run(a: argparse.Namespace) -> dict[str, float | int]:
    torch.set_num_threads(a.threads)
    cfg = load_config(a.config, models_class(a.models))
    ckpt = rebuild(a.models, cfg)
    # The shape size the models were trained with, as the Rust tracker takes it from the manifest.
    points = int(ckpt["meta"].get("points", cfg.siamese3d.points))
    cfg = replace(cfg, siamese3d=replace(cfg.siamese3d, points=points))
    net = DoubleSiamese(cfg, float(ckpt["meta"]["width"]))
    net.load_state_dict(ckpt["model"])
    net.eval()
    ds = Dataset(a.data, apply_rect=cfg.train.apply_rect)
    tracker = EagerTracker(net, cfg, a.candidates)
    times: list[float] = []
    for t in ds.tracklets(cfg.splits.scenes(a.split, ds.scenes), a.cls):
        if len(times) >= a.frames:
            break
        tracker.start(ds.load_points(t.scene, t.frames[0].frame), t.frames[0].box)
        for f in t.frames[1:]:
            if len(times) >= a.frames:
                break
            points = ds.load_points(t.scene, f.frame)
            t0 = time.perf_counter()
            tracker.step(points)
            times.append((time.perf_counter() - t0) * 1e3)
    if not times:
        raise SystemExit(f"error: no {a.cls} frames to time in {a.data} ({a.split})")
    ms = np.asarray(times)
    return {
        "frames": len(times),
        "p50_ms": float(np.percentile(ms, 50)),
        "p99_ms": float(np.percentile(ms, 99)),
        "mean_ms": float(ms.mean()),
        "threads": a.threads,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--models", type=Path, required=True)
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--config", type=Path, default=None)
    ap.add_argument("--split", default="test")
    ap.add_argument("--class", dest="cls", default="Car")
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--candidates", type=int, default=16)
    print(json.dumps(run(ap.parse_args(argv))))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
