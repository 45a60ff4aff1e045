"""Training loop: seeded, resumable, logged (JSONL), on CPU or CUDA unchanged.

    python -m bevtrack_train.train --data DIR --out runs/NAME [--config-name adam] [--width 0.5]
        [--max-steps N] [--resume] [--device auto|cpu|cuda]
    python -m bevtrack_train.train --stage siamese3d --init runs/A/best.pt --data DIR --out runs/B
    python -m bevtrack_train.train --stage rpn --init runs/B/best.pt --data DIR --out runs/C

`--stage siamese3d` trains the 3D Siamese branch alone, on a fresh seeded initialisation, keeping
the BEV RPN of `--init`. Φ2D and Φ3D share no weights, Eq. 4 is a sum of per-branch terms and
Adam's update of a weight only sees that weight's gradient, so this is the joint run's 3D branch
(same samples, same steps) without rasters or AlexNet. It is how 3D-branch variants (the λcomp
ablation, candidate sampling) are compared on one RPN.

`--stage rpn` goes on training the BEV RPN of `--init` (Φ2D and the RPN head, from its weights)
and keeps its 3D Siamese branch bit-equal: a longer RPN schedule without the 3D branch's cost.
It draws its batches from a stream of its own, so it does not repeat the samples `--init` saw.
Without `--init` it trains a fresh RPN alone (e.g. another `--width`); its 3D branch stays
untrained, so export it with `--siamese3d-from` a checkpoint whose 3D branch is trained.

`--evaluate-only --init CKPT` trains nothing: it scores the checkpoint on the validation batches
(the stage picks which branches) and writes OUT/eval.json, e.g. a 3D branch's pick error on
candidates it was not trained with (`--stage siamese3d --jitter-candidates 16`).

Batches are pure functions of (seed, stream, index), so a resumed run draws what the
uninterrupted one would have. Checkpoints: OUT/last.pt (every --checkpoint-every steps and each
epoch) and OUT/best.pt (lowest validation loss). Logs: OUT/steps.jsonl, OUT/epochs.jsonl.
"""

from __future__ import annotations

import argparse
import json
import random
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from .anchors import top_proposals
from .config import Config, OptimConfig, load_config
from .geometry import bev_iou_many
from .kitti import Dataset
from .losses import rpn_loss, siamese3d_loss, total_loss
from .model import DoubleSiamese, branch_state
from .samples import SampleSource


def to_device(batch: dict[str, np.ndarray], device: torch.device) -> dict[str, torch.Tensor]:
    return {k: torch.from_numpy(v).to(device) for k, v in batch.items() if v.dtype != np.float64}


STAGES = ("joint", "siamese3d", "rpn")
# Sample streams: a joint or siamese3d run trains on stream 0; the RPN continuation on a fresh one.
TRAIN_STREAM = {"joint": 0, "siamese3d": 0, "rpn": 2}
VAL_STREAM = 1


def chained_stream_offset(init: dict[str, Any], stage: str) -> int:
    """Where on its stream a run continuing `init` starts: past every batch that the chain of
    `--stage rpn` runs behind `init` drew, so an RPN trained in several legs sees each sample of
    the stream once, as one long run would. Only `--stage rpn` goes on from `init`'s weights; a
    `--stage siamese3d` run re-initialises Φ3D and starts its stream at 0, as a joint run does."""
    if stage != "rpn" or init["meta"].get("stage") != "rpn":
        return 0
    return int(init["meta"].get("stream_offset", 0)) + int(init["step"])


def forward(
    model: DoubleSiamese, t: dict[str, torch.Tensor], stage: str = "joint"
) -> dict[str, torch.Tensor]:
    out: dict[str, torch.Tensor] = {}
    if stage != "rpn":
        out["sim"], out["completion"] = model.siamese3d(t["cand_points"], t["model_points"])
    if stage != "siamese3d":
        out["cls"], out["reg"] = model.rpn(t["model_bev"], t["search_bev"])
    return out


def stage_loss(
    out: dict[str, torch.Tensor], t: dict[str, torch.Tensor], opt: OptimConfig, stage: str
) -> dict[str, torch.Tensor]:
    losses = {"joint": total_loss, "siamese3d": siamese3d_loss, "rpn": rpn_loss}
    return losses[stage](out, t, opt)


def selection_metrics(
    out: dict[str, torch.Tensor], batch: dict[str, np.ndarray]
) -> dict[str, float]:
    """The 3D Siamese pick among a sample's candidates: its distance to the GT centre, and the
    best any candidate reaches."""
    sim = out["sim"].detach().cpu().numpy()
    dist = batch["cand_dist_m"]
    picked = dist[np.arange(dist.shape[0]), sim.argmax(axis=1)]
    return {"sim_pick_dist_m": float(picked.mean()), "sim_best_dist_m": float(dist.min(1).mean())}


def make_optimizer(model: torch.nn.Module, opt: OptimConfig) -> torch.optim.Optimizer:
    if opt.optimizer == "sgd":
        return torch.optim.SGD(
            model.parameters(), lr=opt.lr, momentum=opt.momentum, weight_decay=opt.weight_decay
        )
    if opt.optimizer == "adam":
        return torch.optim.Adam(model.parameters(), lr=opt.lr, weight_decay=opt.weight_decay)
    raise ValueError(f"unknown optimizer '{opt.optimizer}' in config {opt.name}")


def proposal_metrics(
    out: dict[str, torch.Tensor], batch: dict[str, np.ndarray], cfg: Config, src: SampleSource
) -> dict[str, float]:
    """RPN proposals of a batch: top-1 centre error, best-of-top-C error, IoU>0.5 recall."""
    prob = torch.sigmoid(out["cls"]).detach().cpu().numpy()
    reg = out["reg"].detach().cpu().numpy()
    d1, dc, rc = [], [], []
    c = cfg.rpn.candidates
    for b in range(prob.shape[0]):
        length, width = batch["size_lw"][b]
        gx, gy, gyaw = batch["gt_local"][b]
        _, props = top_proposals(prob[b], reg[b], src.anchors, cfg.rpn, length, width, c)
        dist = np.hypot(props[:, 0] - gx, props[:, 1] - gy)
        iou = bev_iou_many(props[:, 0], props[:, 1], props[:, 2], length, width, (gx, gy, gyaw))
        d1.append(dist[0])
        dc.append(dist.min())
        rc.append(float(iou.max() > 0.5))
    return {
        "top1_dist_m": float(np.mean(d1)),
        f"top{c}_best_dist_m": float(np.mean(dc)),
        f"top{c}_recall50": float(np.mean(rc)),
    }


def evaluate(
    model: DoubleSiamese,
    src: SampleSource,
    cfg: Config,
    opt: OptimConfig,
    device: torch.device,
    steps: int,
    seed: int,
    stage: str = "joint",
) -> dict[str, float]:
    model.eval()
    acc: dict[str, list[float]] = {}
    with torch.no_grad():
        for i in range(steps):
            batch = src.batch(seed, VAL_STREAM, i, cfg.train.batch_size)
            t = to_device(batch, device)
            out = forward(model, t, stage)
            parts = {k: float(v) for k, v in stage_loss(out, t, opt, stage).items()}
            if stage != "rpn":
                parts |= selection_metrics(out, batch)
            if stage != "siamese3d":
                parts |= proposal_metrics(out, batch, cfg, src)
            for k, v in parts.items():
                acc.setdefault(k, []).append(v)
    model.train()
    return {k: float(np.mean(v)) for k, v in acc.items()}


def evaluate_only(
    a: argparse.Namespace,
    model: DoubleSiamese,
    val_src: SampleSource | None,
    cfg: Config,
    opt: OptimConfig,
    device: torch.device,
    val_steps: int,
    seed: int,
) -> int:
    if val_src is None:
        raise SystemExit(
            f"--evaluate-only: no validation scenes of split '{a.val_split}' in {a.data}"
        )
    val = evaluate(model, val_src, cfg, opt, device, val_steps, seed, a.stage)
    report = {
        "checkpoint": str(a.init),
        "stage": a.stage,
        "config_name": opt.name,
        "val_steps": val_steps,
        "jitter_candidates": cfg.train.jitter_candidates,
        "target_sigma": cfg.siamese3d.target_sigma,
        **{f"val_{k}": v for k, v in val.items()},
    }
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "eval.json").write_text(json.dumps(report, indent=2))
    print(json.dumps(report))
    return 0


def save_checkpoint(path: Path, state: dict[str, Any]) -> None:
    tmp = path.with_suffix(".tmp")
    torch.save(state, tmp)
    tmp.replace(path)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--data", required=True, type=Path, help="KITTI-format root (holds training/)")
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--config", type=Path, default=None, help="configs/bevtrack.toml by default")
    ap.add_argument("--config-name", default=None, help="a [train.configs.NAME] table")
    ap.add_argument("--class", dest="cls", default="Car")
    ap.add_argument("--width", type=float, default=None, help="override [train] width")
    ap.add_argument("--batch-size", type=int, default=None)
    ap.add_argument("--epochs", type=int, default=None)
    ap.add_argument("--steps-per-epoch", type=int, default=None)
    ap.add_argument("--val-steps", type=int, default=None)
    ap.add_argument(
        "--max-steps", type=int, default=None, help="stop after this many steps (smoke runs)"
    )
    ap.add_argument("--points", type=int, default=None, help="override [siamese3d] points")
    ap.add_argument("--train-split", default="train")
    ap.add_argument("--val-split", default="val")
    ap.add_argument("--checkpoint-every", type=int, default=100)
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--device", default="auto")
    ap.add_argument("--stage", choices=STAGES, default="joint", help="what to train")
    ap.add_argument(
        "--init",
        type=Path,
        default=None,
        help="checkpoint whose RPN stage siamese3d keeps, or whose RPN stage rpn trains on",
    )
    ap.add_argument("--lr", type=float, default=None, help="override the config's learning rate")
    ap.add_argument(
        "--evaluate-only",
        action="store_true",
        help="score --init on the validation batches into OUT/eval.json; no training",
    )
    ap.add_argument(
        "--jitter-candidates", type=int, default=None, help="override [train] jitter_candidates"
    )
    ap.add_argument(
        "--target-sigma", type=float, default=None, help="override [siamese3d] target_sigma"
    )
    ap.add_argument("--no-progress", action="store_true")
    a = ap.parse_args(argv)

    cfg = load_config(a.config, a.cls)
    tc = cfg.train
    opt = tc.optim(a.config_name)
    if a.lr is not None:
        opt = replace(opt, lr=a.lr)
    width = a.width if a.width is not None else tc.width
    batch_size = a.batch_size or tc.batch_size
    epochs = a.epochs or tc.epochs
    spe = a.steps_per_epoch or tc.steps_per_epoch
    val_steps = a.val_steps if a.val_steps is not None else tc.val_steps
    if a.points is not None:
        cfg = replace(cfg, siamese3d=replace(cfg.siamese3d, points=a.points))
    if a.target_sigma is not None:
        cfg = replace(cfg, siamese3d=replace(cfg.siamese3d, target_sigma=a.target_sigma))
    if a.jitter_candidates is not None:
        cfg = replace(cfg, train=replace(cfg.train, jitter_candidates=a.jitter_candidates))
    if a.init is None and (a.stage == "siamese3d" or a.evaluate_only):
        ap.error("--stage siamese3d and --evaluate-only need --init (a checkpoint)")
    if a.init is not None and a.stage == "joint" and not a.evaluate_only:
        ap.error("--init goes with --stage siamese3d or rpn, or with --evaluate-only")
    device = torch.device(
        "cuda"
        if a.device == "auto" and torch.cuda.is_available()
        else ("cpu" if a.device == "auto" else a.device)
    )
    seed = tc.seed
    torch.manual_seed(seed)
    random.seed(seed)

    ds = Dataset(a.data, apply_rect=tc.apply_rect)
    # Each branch trained alone skips the inputs of the other.
    rasters, shapes = a.stage != "siamese3d", a.stage != "rpn"
    train_src = SampleSource(
        ds,
        cfg.splits.scenes(a.train_split, ds.scenes),
        a.cls,
        cfg,
        not a.no_progress,
        rasters,
        shapes,
    )
    val_scenes = [s for s in cfg.splits.scenes(a.val_split, ds.scenes) if s in ds.scenes]
    val_src = (
        SampleSource(ds, val_scenes, a.cls, cfg, not a.no_progress, rasters, shapes)
        if val_scenes and val_steps > 0
        else None
    )

    init_meta: dict[str, Any] | None = None
    stream_offset = 0
    if a.init is not None:
        init = torch.load(a.init, map_location="cpu", weights_only=False)
        init_meta = init["meta"]
        width = init_meta["width"]
        stream_offset = chained_stream_offset(init, a.stage)
    model = DoubleSiamese(cfg, width).to(device)
    trained: torch.nn.Module = model
    if a.evaluate_only:
        model.load_state_dict(init["model"])
        return evaluate_only(a, model, val_src, cfg, opt, device, val_steps, seed)
    if a.stage == "siamese3d":
        model.rpn.load_state_dict(branch_state(init["model"], "rpn"))
        model.rpn.requires_grad_(False)
        trained = model.siamese3d
    elif a.stage == "rpn":
        if a.init is not None:
            model.load_state_dict(init["model"])
        model.siamese3d.requires_grad_(False)
        trained = model.rpn
    optimizer = make_optimizer(trained, opt)
    sched = torch.optim.lr_scheduler.ReduceLROnPlateau(
        optimizer, factor=opt.plateau_factor, patience=opt.plateau_patience
    )
    a.out.mkdir(parents=True, exist_ok=True)
    step, best = 0, float("inf")
    last = a.out / "last.pt"
    if a.resume and last.exists():
        st = torch.load(last, map_location=device, weights_only=False)
        model.load_state_dict(st["model"])
        optimizer.load_state_dict(st["optimizer"])
        sched.load_state_dict(st["scheduler"])
        step, best = st["step"], st["best_val"]
        torch.set_rng_state(st["torch_rng"])
    meta = {
        "config_name": opt.name,
        "width": width,
        "batch_size": batch_size,
        "class": a.cls,
        "data": str(a.data),
        "train_scenes": [s for s in cfg.splits.scenes(a.train_split, ds.scenes) if s in ds.scenes],
        "val_scenes": val_scenes,
        "seed": seed,
        "points": cfg.siamese3d.points,
        "device": str(device),
        "train_frames": len(train_src),
        "stage": a.stage,
        "stream_offset": stream_offset,
        "init_from": None if a.init is None else {"checkpoint": str(a.init), "meta": init_meta},
        "lr": opt.lr,
        "jitter_candidates": cfg.train.jitter_candidates,
        "jitter_std": list(cfg.train.jitter_std),
        "target_sigma": cfg.siamese3d.target_sigma,
    }
    (a.out / "run.json").write_text(json.dumps(meta, indent=2))
    total_steps = epochs * spe
    stop = min(total_steps, a.max_steps) if a.max_steps is not None else total_steps

    def state() -> dict[str, Any]:
        return {
            "model": model.state_dict(),
            "optimizer": optimizer.state_dict(),
            "scheduler": sched.state_dict(),
            "step": step,
            "best_val": best,
            "torch_rng": torch.get_rng_state(),
            "meta": meta,
        }

    model.train()
    bar = tqdm(total=stop, initial=step, desc=f"train w={width}", disable=a.no_progress)
    with (
        open(a.out / "steps.jsonl", "a") as steps_log,
        open(a.out / "epochs.jsonl", "a") as epochs_log,
    ):
        while step < stop:
            t0 = time.perf_counter()
            batch = train_src.batch(seed, TRAIN_STREAM[a.stage], stream_offset + step, batch_size)
            t1 = time.perf_counter()
            tb = to_device(batch, device)
            parts = stage_loss(forward(model, tb, a.stage), tb, opt, a.stage)
            optimizer.zero_grad(set_to_none=True)
            parts["loss"].backward()
            optimizer.step()
            if device.type == "cuda":
                torch.cuda.synchronize()
            t2 = time.perf_counter()
            step += 1
            rec = {
                "step": step,
                **{k: float(v.detach()) for k, v in parts.items()},
                "lr": optimizer.param_groups[0]["lr"],
                "data_s": t1 - t0,
                "compute_s": t2 - t1,
            }
            steps_log.write(json.dumps(rec) + "\n")
            steps_log.flush()
            bar.set_postfix(loss=f"{rec['loss']:.4f}", s_step=f"{t2 - t0:.2f}")
            bar.update(1)
            end_epoch = step % spe == 0 or step == stop
            if end_epoch and val_src is not None:
                val = evaluate(model, val_src, cfg, opt, device, val_steps, seed, a.stage)
                sched.step(val["loss"])
                epochs_log.write(
                    json.dumps(
                        {
                            "step": step,
                            "epoch": (step - 1) // spe + 1,
                            **{f"val_{k}": v for k, v in val.items()},
                        }
                    )
                    + "\n"
                )
                epochs_log.flush()
                if val["loss"] < best:
                    best = val["loss"]
                    save_checkpoint(a.out / "best.pt", state() | {"val": val})
            if end_epoch or step % a.checkpoint_every == 0:
                save_checkpoint(last, state())
    bar.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
