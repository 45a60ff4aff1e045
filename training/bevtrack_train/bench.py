"""Seconds per training step (forward + backward + optimiser) at given widths and point counts,
on synthetic tensors of the real shapes (data preparation is timed separately by train.py).

    python -m bevtrack_train.bench --widths 1 0.5 0.25 --points 2048 512 --batch 8 --steps 3
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace

import torch

from .config import load_config
from .losses import total_loss
from .model import DoubleSiamese
from .train import forward, make_optimizer


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--widths", type=float, nargs="+", default=[1.0, 0.5, 0.25])
    ap.add_argument("--points", type=int, nargs="+", default=[2048])
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--steps", type=int, default=3)
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    a = ap.parse_args(argv)
    cfg0 = load_config()
    dev = torch.device(a.device)
    mp, sp = cfg0.bev.model_size_px, cfg0.bev.search_size_px
    b, m = a.batch, cfg0.rpn.samples_per_frame
    for n in a.points:
        cfg = replace(cfg0, siamese3d=replace(cfg0.siamese3d, points=n))
        for w in a.widths:
            torch.manual_seed(0)
            model = DoubleSiamese(cfg, w).to(dev)
            opt = make_optimizer(model, cfg.train.optim())
            t = {
                "model_bev": torch.rand(b, 3, mp, mp, device=dev),
                "search_bev": torch.rand(b, 3, sp, sp, device=dev),
                "anchor_index": torch.randint(0, 1445, (b, m), device=dev),
                "cls_label": torch.zeros(b, m, device=dev),
                "positive": torch.zeros(b, m, dtype=torch.bool, device=dev),
                "reg_target": torch.zeros(b, m, 2, device=dev),
                "cand_points": torch.randn(b, m, n, 3, device=dev),
                "sim_target": torch.rand(b, m, device=dev),
                "model_points": torch.randn(b, n, 3, device=dev),
            }
            t["positive"][:, :16] = True
            parts: dict[str, list[float]] = {"rpn": [], "siamese3d": []}
            for i in range(a.steps + 1):
                # Each branch alone, forward + backward (the step below runs both).
                t0 = time.perf_counter()
                cls, reg = model.rpn(t["model_bev"], t["search_bev"])
                (cls.sum() + reg.sum()).backward()
                t1 = time.perf_counter()
                sim, comp = model.siamese3d(t["cand_points"], t["model_points"])
                (sim.sum() + comp.sum()).backward()
                t2 = time.perf_counter()
                if i > 0:
                    parts["rpn"].append(t1 - t0)
                    parts["siamese3d"].append(t2 - t1)
            times = []
            for i in range(a.steps + 1):
                t0 = time.perf_counter()
                loss = total_loss(forward(model, t), t, cfg.train.optim())["loss"]
                opt.zero_grad()
                loss.backward()
                opt.step()
                if dev.type == "cuda":
                    torch.cuda.synchronize()
                if i > 0:
                    times.append(time.perf_counter() - t0)
            rec = {
                "device": str(dev),
                "threads": torch.get_num_threads(),
                "width": w,
                "points": n,
                "batch": b,
                "s_per_step": sum(times) / len(times),
                "min_s": min(times),
                "rpn_fwd_bwd_s": min(parts["rpn"]),
                "siamese3d_fwd_bwd_s": min(parts["siamese3d"]),
            }
            print(json.dumps(rec), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
