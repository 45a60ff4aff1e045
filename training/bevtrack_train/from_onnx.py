"""A training checkpoint rebuilt from exported graphs, so that bundled models can seed new runs.

    python -m bevtrack_train.from_onnx --models ../models --out runs/bundled.pt

The ONNX graphs hold every weight of Φ2D and of the PointNet encoder; checkpoints are not
committed (and a machine's runs/ do not outlive it), so this is how a run that must share the
bundled BEV RPN — the completion ablation, a PointNet variant — gets it:

    python -m bevtrack_train.train --stage siamese3d --init runs/bundled.pt ...
    python -m bevtrack_train.export --checkpoint runs/bundled.pt --siamese3d-from runs/B/best.pt

Named initializers map to the state dict by name. The exporter folds each backbone BatchNorm
into the convolution before it, so a graph holds one anonymous (weight, bias) pair per backbone
convolution, in graph order: the search graph's pairs become the shared convolutions (with
identity search BatchNorms), and the template BatchNorms become the per-channel ratio of the
template graph's folded weights to those. The PointNet graph's Linear layers carry its folded
BatchNorms, which become identities. The shape-completion decoder is not exported and stays at
its seeded initialisation. The rebuilt network must reproduce the golden outputs saved at
export (≤ 1e-4), so a wrong mapping is an error, not a silent mismatch.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from .config import Config, load_config
from .export import PointNetGraph, SearchGraph, TemplateGraph
from .model import DoubleSiamese

GOLDEN_TOLERANCE = 1e-4
# The branch prefix each graph's named initializers lack in the DoubleSiamese state dict.
GRAPH_PREFIX = {"template.onnx": "", "search_rpn.onnx": "", "pointnet.onnx": "siamese3d."}
# The backbone branch whose BatchNorms each RPN graph has folded into its convolutions.
BRANCH_OF_GRAPH = {"template.onnx": "template", "search_rpn.onnx": "search"}


class RebuildError(ValueError):
    """A model directory that cannot be turned into a checkpoint; the message names the file."""


def _graph_weights(path: Path) -> tuple[dict[str, np.ndarray], list[tuple[np.ndarray, np.ndarray]]]:
    """Named initializers, and the anonymous (weight, bias) pairs of folded convolutions in graph
    order."""
    import onnx
    from onnx import numpy_helper

    try:
        graph = onnx.load(str(path)).graph
    except Exception as e:  # noqa: BLE001 — onnx raises several types for a bad file
        raise RebuildError(f"{path}: not a readable ONNX model ({e})") from e
    inits = {i.name: numpy_helper.to_array(i) for i in graph.initializer}
    named = {k: v for k, v in inits.items() if not k.startswith("onnx::")}
    folded = [
        (inits[n.input[1]], inits[n.input[2]])
        for n in graph.node
        if n.op_type == "Conv" and len(n.input) == 3 and n.input[1].startswith("onnx::")
    ]
    return named, folded


def _identity_norm(state: dict[str, torch.Tensor], name: str, eps: float) -> set[str]:
    """Sets BatchNorm `name` to scale 1 and shift 0 in eval mode; returns the keys it filled."""
    c = state[f"{name}.weight"].shape[0]
    state[f"{name}.weight"] = torch.ones(c)
    state[f"{name}.bias"] = torch.zeros(c)
    state[f"{name}.running_mean"] = torch.zeros(c)
    # A variance whose sum with eps is exactly 1 in float32, so that folding the identity again
    # reproduces the weights bit for bit.
    var = torch.tensor(1.0) - torch.tensor(eps)
    while float(var + torch.tensor(eps)) != 1.0:
        var = torch.nextafter(var, torch.tensor(2.0 if float(var + eps) < 1.0 else 0.0))
    state[f"{name}.running_var"] = torch.full((c,), float(var))
    return {f"{name}.{k}" for k in ("weight", "bias", "running_mean", "running_var")}


def _unfold_backbone(
    model: DoubleSiamese,
    state: dict[str, torch.Tensor],
    folded: dict[str, list[tuple[np.ndarray, np.ndarray]]],
    path: Path,
) -> set[str]:
    """Shared convolutions and both branches' BatchNorms from each graph's folded convolutions."""
    bb = model.rpn.backbone
    n = len(bb.convs)
    for branch in bb.BRANCHES:
        if len(folded.get(branch, [])) < n:
            raise RebuildError(
                f"{path}: the {branch} graph has {len(folded.get(branch, []))} folded "
                f"convolutions, not {n}; exported from another design?"
            )
    filled: set[str] = set()
    for i in range(n):
        ws, bs = (torch.from_numpy(v.copy()) for v in folded["search"][i])
        wt, bt = (torch.from_numpy(v.copy()) for v in folded["template"][i])
        conv = f"rpn.backbone.convs.{i}"
        state[f"{conv}.weight"], state[f"{conv}.bias"] = ws, bs
        filled |= {f"{conv}.weight", f"{conv}.bias"}
        eps = bb.norms["search"][i].eps
        filled |= _identity_norm(state, f"rpn.backbone.norms.search.{i}", eps)
        name = f"rpn.backbone.norms.template.{i}"
        filled |= _identity_norm(state, name, eps)
        flat_s, flat_t = ws.reshape(ws.shape[0], -1), wt.reshape(wt.shape[0], -1)
        ratio = (flat_s * flat_t).sum(1) / (flat_s * flat_s).sum(1).clamp_min(1e-30)
        state[f"{name}.weight"], state[f"{name}.bias"] = ratio, bt - ratio * bs
    return filled


def models_class(models: Path) -> str | None:
    """The class a model directory was trained for (its manifest's training.class), if it says."""
    try:
        training = json.loads((models / "manifest.json").read_text()).get("training") or {}
    except (OSError, ValueError):
        return None
    cls = training.get("class")
    return cls if isinstance(cls, str) else None


def rebuild(models: Path, cfg: Config) -> dict[str, Any]:
    """The checkpoint (the format train.py saves) of the network behind `models/`."""
    manifest_path = models / "manifest.json"
    try:
        manifest = json.loads(manifest_path.read_text())
        meta = dict(manifest["training"])
        width = float(meta["width"])
    except (OSError, ValueError, KeyError) as e:
        raise RebuildError(f"{manifest_path}: no training width to rebuild from ({e})") from e
    # The decoder's output size follows the point count the models were trained with.
    points = int(meta.get("points", cfg.siamese3d.points))
    cfg = replace(cfg, siamese3d=replace(cfg.siamese3d, points=points))
    torch.manual_seed(int(meta.get("seed", 0)))
    model = DoubleSiamese(cfg, width)
    state = model.state_dict()
    filled: set[str] = set()
    folded: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
    for file, prefix in GRAPH_PREFIX.items():
        named, pairs = _graph_weights(models / file)
        for name, value in named.items():
            key = prefix + name
            if key not in state or tuple(state[key].shape) != value.shape:
                want = None if key not in state else tuple(state[key].shape)
                raise RebuildError(
                    f"{models / file}: initializer {name} {value.shape} has no match "
                    f"(state dict: {want}); exported at another width or design?"
                )
            tensor = torch.from_numpy(value.copy())
            if key in filled and not torch.equal(state[key], tensor):
                raise RebuildError(f"{models / file}: {name} differs from the other graph's")
            state[key] = tensor
            filled.add(key)
        if file in BRANCH_OF_GRAPH:
            folded[BRANCH_OF_GRAPH[file]] = pairs
    filled |= _unfold_backbone(model, state, folded, models)
    for name, m in model.siamese3d.encoder.named_modules():
        if isinstance(m, nn.BatchNorm1d) and f"siamese3d.encoder.{name}.weight" not in filled:
            filled |= _identity_norm(state, f"siamese3d.encoder.{name}", m.eps)
    # Everything the graphs carry must have been found in them; BatchNorm's step counter is
    # the one tensor no graph holds.
    missing = [
        k
        for k in state
        if k.startswith(("rpn.", "siamese3d.encoder."))
        and k not in filled
        and not k.endswith("num_batches_tracked")
    ]
    if missing:
        raise RebuildError(f"{models}: graphs lack {', '.join(missing)}")
    model.load_state_dict(state)
    worst = check_golden(model, models)
    meta["rebuilt_from"] = {
        "models": str(models),
        "golden_max_abs_diff": worst,
        "graphs_sha256": {k: v["sha256"] for k, v in manifest.get("graphs", {}).items()},
    }
    return {"model": model.state_dict(), "step": manifest.get("step", 0), "meta": meta}


def check_golden(model: DoubleSiamese, models: Path) -> float:
    """Largest difference between the rebuilt network and the golden outputs saved at export."""
    g = models / "golden"

    def load(name: str) -> torch.Tensor:
        return torch.from_numpy(np.load(g / f"{name}.npy"))

    model.eval()
    with torch.no_grad():
        ck, rk = TemplateGraph(model)(load("model_bev"))
        prob, reg = SearchGraph(model)(load("search_bev"), load("cls_kernel"), load("reg_kernel"))
        emb = PointNetGraph(model)(load("points"))
    worst = 0.0
    for name, got in (
        ("cls_kernel", ck),
        ("reg_kernel", rk),
        ("cls_prob", prob),
        ("reg", reg),
        ("embedding", emb),
    ):
        diff = float((got - load(name)).abs().max())
        if diff > GOLDEN_TOLERANCE:
            raise RebuildError(
                f"{g / name}.npy: the rebuilt network differs by {diff:.2e} (> {GOLDEN_TOLERANCE})"
            )
        worst = max(worst, diff)
    return worst


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--models", type=Path, required=True, help="an exported model directory")
    ap.add_argument("--config", type=Path, default=None)
    ap.add_argument("--out", type=Path, required=True, help="checkpoint to write (.pt)")
    a = ap.parse_args(argv)
    cfg = load_config(a.config, models_class(a.models))
    try:
        ckpt = rebuild(a.models, cfg)
    except RebuildError as e:
        ap.exit(2, f"error: {e}\n")
    a.out.parent.mkdir(parents=True, exist_ok=True)
    torch.save(ckpt, a.out)
    worst = ckpt["meta"]["rebuilt_from"]["golden_max_abs_diff"]
    print(f"{a.out}: rebuilt from {a.models}; golden outputs reproduced to {worst:.1e}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
