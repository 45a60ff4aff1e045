"""ONNX export of a trained checkpoint, with a manifest and golden vectors for Rust parity tests.

    python -m bevtrack_train.export --checkpoint runs/NAME/best.pt --out ../models [--data DIR]

Writes OUT/template.onnx (model raster → correlation kernels), OUT/search_rpn.onnx (search
raster + kernels → cls probabilities, reg), OUT/pointnet.onnx (points → embedding), all with a
dynamic batch (and a dynamic point count for the PointNet); OUT/golden/*.npy (little-endian
float32, C order) + bev_cases.json (inputs and PyTorch outputs of each graph, and BEV / crop
cases: points + box in, tensor out; proposals.json: the ranked, decoded top anchors of the
golden search output);
OUT/manifest.json (sha256, input/output names and shapes, config snapshot, data and seeds,
training-code commit, validation metrics, ORT-vs-PyTorch differences when onnxruntime exists).
"""

from __future__ import annotations

import argparse
import copy
import hashlib
import json
import os
import subprocess
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.nn.utils.fusion import fuse_linear_bn_eval

from .anchors import make_anchors, top_proposals
from .bev import model_bev, search_bev, to_canonical
from .config import Config, load_config
from .geometry import Box
from .model import DoubleSiamese, branch_state
from .shapes import crop_canonical

OPSET = 17
MAX_FILE_BYTES = 25 * 1024 * 1024


class TemplateGraph(nn.Module):
    def __init__(self, m: DoubleSiamese):
        super().__init__()
        self.rpn = m.rpn

    def forward(self, model_bev: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.rpn.template(model_bev)


class SearchGraph(nn.Module):
    def __init__(self, m: DoubleSiamese):
        super().__init__()
        self.rpn = m.rpn

    def forward(
        self, search_bev: torch.Tensor, cls_kernel: torch.Tensor, reg_kernel: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        cls, reg = self.rpn.search(search_bev, cls_kernel, reg_kernel)
        return torch.sigmoid(cls), reg


class PointNetGraph(nn.Module):
    """The PointNet encoder with each BatchNorm folded into the Linear layer before it: the
    exporter folds BatchNorm only into convolutions, and ONNX Runtime fuses no Gemm +
    BatchNormalization, which then cost 16 % of the graph's time (docs/performance.md). The
    folded layers keep their state-dict names; the BatchNorms become identities."""

    def __init__(self, m: DoubleSiamese):
        super().__init__()
        self.encoder = copy.deepcopy(m.siamese3d.encoder).eval()
        layers = self.encoder.mlp
        for i, layer in enumerate(layers):
            if isinstance(layer, nn.BatchNorm1d):
                linear = layers[i - 1]
                assert isinstance(linear, nn.Linear), "every BatchNorm follows a Linear layer"
                layers[i - 1] = fuse_linear_bn_eval(linear, layer)
                layers[i] = nn.Identity()

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        return self.encoder(points)


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def git_commit() -> str:
    try:
        return subprocess.run(
            ["git", "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            check=True,
            cwd=Path(__file__).parent,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def golden_inputs(cfg: Config, batch: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Sparse raster-like inputs (most pixels 0, like real rasters) and box-like point sets."""

    def raster(size: int) -> np.ndarray:
        # 8 % occupied pixels: occupancy 1, height and density in [0, 1).
        shape = (batch, cfg.bev.channels, size, size)
        occupied = rng.random((batch, 1, size, size)) < 0.08
        r = np.where(occupied, rng.random(shape), 0.0).astype(np.float32)
        r[:, : cfg.bev.vertical_slices] = np.where(occupied, 1.0, 0.0)
        return r

    pts = rng.uniform(-1.0, 1.0, (batch, cfg.siamese3d.points, 3)).astype(np.float32) * np.array(
        [2.0, 0.9, 0.8], np.float32
    )
    return {
        "model_bev": raster(cfg.bev.model_size_px),
        "search_bev": raster(cfg.bev.search_size_px),
        "points": pts,
    }


def bev_cases(cfg: Config, rng: np.random.Generator) -> list[dict[str, Any]]:
    """Points + box in, tensors out: search raster, model raster of the box crop, canonical crop."""
    cases = []
    for i in range(3):
        box = Box(
            float(rng.uniform(5, 30)),
            float(rng.uniform(-10, 10)),
            float(rng.uniform(-1.2, -0.5)),
            float(rng.uniform(3.5, 4.5)),
            float(rng.uniform(1.5, 1.9)),
            float(rng.uniform(1.3, 1.7)),
            float(rng.uniform(-np.pi, np.pi)),
        )
        local = np.concatenate(
            [
                rng.uniform(-6, 6, (4000, 3)) * np.array([1, 1, 0.4]),
                rng.uniform(-0.5, 0.5, (1500, 3)) * np.array([box.l, box.w, box.h]),
            ]
        )
        world = box.to_world(local)
        pts = np.concatenate([world, rng.uniform(0, 1, (world.shape[0], 1))], axis=1).astype(
            np.float32
        )
        if i == 2:
            pts = pts[:0]
        crop = crop_canonical(pts, box, cfg.tracker.crop_scale)
        cases.append(
            {
                "name": f"case{i}",
                "box": box.to_array(),
                "points": pts,
                "search_bev": search_bev(pts, box, cfg.bev),
                "canonical": to_canonical(pts, box),
                "crop_canonical": crop,
                "model_bev_of_crop": model_bev(crop, cfg.bev),
            }
        )
    return cases


# The tracked box size of the proposal case (a typical KITTI car, l × w in m).
PROPOSAL_CASE_SIZE = (3.9, 1.6)
# The suppression radius of golden/proposals_nms.json.
NMS_CASE_RADIUS_M = 1.0


def proposal_case(cls_prob: np.ndarray, reg: np.ndarray, cfg: Config, top: int) -> dict[str, Any]:
    """The inference-time proposals of one search output: anchor indices ranked by windowed
    score (best first) and their decoded canonical (x, y, yaw), for a box of PROPOSAL_CASE_SIZE.
    cls_prob (K, S, S), reg (2K, S, S) of batch item 0 of the golden search graph outputs."""
    length, width = PROPOSAL_CASE_SIZE
    anchors = make_anchors(cfg.rpn, cfg.bev)
    order, decoded = top_proposals(cls_prob, reg, anchors, cfg.rpn, length, width, top)
    return {
        "description": "golden/cls_prob.npy[batch_index] and golden/reg.npy[batch_index] "
        "→ top anchor indices a = k·S² + i·S + j ranked by (1 − w)·prob + w·window (stable, "
        "best first), decoded to canonical (x, y, yaw) for a box of length × width, none within "
        "nms_radius_m of a better kept centre; "
        "indices equal, values within 1e-5",
        "cls_prob": "golden/cls_prob.npy",
        "reg": "golden/reg.npy",
        "batch_index": 0,
        "length": length,
        "width": width,
        "window_influence": cfg.rpn.window_influence,
        "nms_radius_m": cfg.rpn.nms_radius_m,
        "top": top,
        "indices": [int(i) for i in order],
        "proposals": [[float(v) for v in row] for row in decoded],
    }


PATH_KEYS = ("data", "checkpoint", "models")


def portable_paths(meta: Any) -> Any:
    """`meta` with every path the training machine wrote cut to its last component: a manifest
    ships with the models, and the data fingerprint, not a path, names the data."""
    if isinstance(meta, dict):
        return {
            k: Path(v).name if k in PATH_KEYS and isinstance(v, str) else portable_paths(v)
            for k, v in meta.items()
        }
    if isinstance(meta, list):
        return [portable_paths(v) for v in meta]
    return meta


def export(model: DoubleSiamese, cfg: Config, out: Path, extra: dict[str, Any]) -> dict[str, Any]:
    model = model.eval().cpu()
    out.mkdir(parents=True, exist_ok=True)
    gdir = out / "golden"
    gdir.mkdir(exist_ok=True)
    rng = np.random.default_rng(20191)
    inp = golden_inputs(cfg, 2, rng)
    with torch.no_grad():
        ck, rk = model.rpn.template(torch.from_numpy(inp["model_bev"]))
        cls, reg = SearchGraph(model)(torch.from_numpy(inp["search_bev"]), ck, rk)
        emb = model.siamese3d.encoder(torch.from_numpy(inp["points"]))
    graphs = {
        "template": (
            TemplateGraph(model),
            ("model_bev",),
            ("cls_kernel", "reg_kernel"),
            (torch.from_numpy(inp["model_bev"]),),
            {"model_bev": {0: "batch"}, "cls_kernel": {0: "batch"}, "reg_kernel": {0: "batch"}},
        ),
        "search_rpn": (
            SearchGraph(model),
            ("search_bev", "cls_kernel", "reg_kernel"),
            ("cls_prob", "reg"),
            (torch.from_numpy(inp["search_bev"]), ck, rk),
            {
                "search_bev": {0: "batch"},
                "cls_kernel": {0: "batch"},
                "reg_kernel": {0: "batch"},
                "cls_prob": {0: "batch"},
                "reg": {0: "batch"},
            },
        ),
        "pointnet": (
            PointNetGraph(model),
            ("points",),
            ("embedding",),
            (torch.from_numpy(inp["points"]),),
            {"points": {0: "batch", 1: "points"}, "embedding": {0: "batch"}},
        ),
    }
    tensors = {
        "model_bev": inp["model_bev"],
        "search_bev": inp["search_bev"],
        "points": inp["points"],
        "cls_kernel": ck.numpy(),
        "reg_kernel": rk.numpy(),
        "cls_prob": cls.numpy(),
        "reg": reg.numpy(),
        "embedding": emb.numpy(),
    }
    manifest: dict[str, Any] = {"format": 1, "opset": OPSET, "graphs": {}}
    for name, (mod, ins, outs, args, dyn) in graphs.items():
        path = out / f"{name}.onnx"
        torch.onnx.export(
            mod,
            args,
            str(path),
            input_names=list(ins),
            output_names=list(outs),
            dynamic_axes=dyn,
            opset_version=OPSET,
            dynamo=False,
        )
        size = path.stat().st_size
        entry = {
            "file": path.name,
            "sha256": sha256(path),
            "bytes": size,
            "within_25MB": size <= MAX_FILE_BYTES,
            # The Rust `infer::Signature` layout: ordered {name, shape}, -1 = dynamic; float32.
            "inputs": [{"name": n, "shape": _sym(tensors[n].shape, dyn.get(n, {}))} for n in ins],
            "outputs": [{"name": n, "shape": _sym(tensors[n].shape, dyn.get(n, {}))} for n in outs],
            "golden_inputs": [f"golden/{n}.npy" for n in ins],
            "golden_outputs": [f"golden/{n}.npy" for n in outs],
        }
        manifest["graphs"][name] = entry
    for n, v in tensors.items():
        np.save(gdir / f"{n}.npy", np.ascontiguousarray(v, dtype="<f4"))
    cases = []
    for c in bev_cases(cfg, np.random.default_rng(7)):
        files = {}
        for k in ("points", "search_bev", "canonical", "crop_canonical", "model_bev_of_crop"):
            f = f"golden/bev_{c['name']}_{k}.npy"
            np.save(out / f, np.ascontiguousarray(c[k], dtype="<f4"))
            files[k] = f
        cases.append({"name": c["name"], "box": c["box"], "files": files})
    (gdir / "bev_cases.json").write_text(
        json.dumps(
            {
                "description": "points (f32 N×4, velodyne) + box [x,y,z,l,w,h,yaw] → search_bev "
                "(to_canonical + "
                "rasterise at the search size), canonical (to_canonical), crop_canonical (crop at "
                "[tracker] crop_scale, canonical, input order), model_bev_of_crop; "
                "max abs diff ≤ 1e-5",
                "crop_scale": cfg.tracker.crop_scale,
                "cases": cases,
            },
            indent=1,
        )
    )
    # The configured proposals, and the same output thinned by NMS whatever the configuration
    # says, so the Rust mirror of the suppression is held to the Python's either way.
    nms = replace(cfg, rpn=replace(cfg.rpn, nms_radius_m=NMS_CASE_RADIUS_M))
    for name, case_cfg in (("proposals.json", cfg), ("proposals_nms.json", nms)):
        case = proposal_case(
            tensors["cls_prob"][0], tensors["reg"][0], case_cfg, cfg.rpn.candidates
        )
        (gdir / name).write_text(json.dumps(case, indent=1))
    manifest["ort_vs_torch_max_abs_diff"] = ort_check(out, manifest, tensors)
    manifest["config"] = cfg.snapshot()
    # Overrides of the run (e.g. --points) live in the dataclasses, not in the TOML text.
    manifest["config"]["siamese3d"]["points"] = cfg.siamese3d.points
    manifest["code_commit"] = git_commit()
    manifest |= extra
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1, default=str))
    return manifest


def _sym(shape: tuple[int, ...], dyn: dict[int, str]) -> list[int]:
    return [-1 if i in dyn else int(s) for i, s in enumerate(shape)]


def ort_check(
    out: Path, manifest: dict[str, Any], tensors: dict[str, np.ndarray]
) -> dict[str, float] | None:
    try:
        import onnxruntime as ort
    except ImportError:
        return None
    diffs = {}
    for name, g in manifest["graphs"].items():
        sess = ort.InferenceSession(str(out / g["file"]), providers=["CPUExecutionProvider"])
        outs = [o["name"] for o in g["outputs"]]
        res = sess.run(outs, {i["name"]: tensors[i["name"]] for i in g["inputs"]})
        diffs[name] = max(
            float(np.max(np.abs(r - tensors[n]))) for r, n in zip(res, outs, strict=True)
        )
    return diffs


def dataset_fingerprint(root: Path, scenes: list[int]) -> str:
    """The Rust `Dataset::fingerprint` of `scenes`: per present scene, its id (u32 LE) + label
    bytes, its id + calib bytes, then each velodyne file's name and size (u64 LE), by name."""
    h = hashlib.sha256()
    for s in scenes:
        label = root / "training" / "label_02" / f"{s:04d}.txt"
        if not label.exists():
            continue
        for p in (label, root / "training" / "calib" / f"{s:04d}.txt"):
            h.update(s.to_bytes(4, "little"))
            h.update(p.read_bytes())
        vdir = root / "training" / "velodyne" / f"{s:04d}"
        if vdir.is_dir():
            for name, size in sorted((e.name, e.stat().st_size) for e in vdir.iterdir()):
                h.update(name.encode())
                h.update(size.to_bytes(8, "little"))
    return h.hexdigest()


def take_siamese3d(model: DoubleSiamese, path: Path, meta: dict[str, Any]) -> dict[str, Any]:
    """Loads the 3D Siamese branch of checkpoint `path` into `model` (Φ2D and Φ3D share no
    weights); its provenance for the manifest."""
    st = torch.load(path, map_location="cpu", weights_only=False)
    theirs = st["meta"]
    if theirs.get("points") != meta.get("points"):
        raise SystemExit(
            f"{path}: trained with {theirs.get('points')} points per shape, the checkpoint "
            f"with {meta.get('points')}"
        )
    model.siamese3d.load_state_dict(branch_state(st["model"], "siamese3d"))
    return {
        "checkpoint": str(path),
        "step": st["step"],
        "meta": theirs,
        "validation": st.get("val"),
    }


def link_identical(out: Path, reference: Path) -> list[str]:
    """Replaces each file under `out` whose twin under `reference` has the same bytes by a
    relative symlink to the twin; returns the linked paths (relative to `out`)."""
    linked = []
    for f in sorted(p for p in out.rglob("*") if p.is_file() and not p.is_symlink()):
        rel = f.relative_to(out)
        twin = reference / rel
        if twin.is_file() and twin.read_bytes() == f.read_bytes():
            target = os.path.relpath(twin.resolve(), f.parent.resolve())
            f.unlink()
            f.symlink_to(target)
            linked.append(str(rel))
    return linked


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--checkpoint", type=Path, help="a training checkpoint (best.pt / last.pt)")
    ap.add_argument(
        "--untrained-width",
        type=float,
        default=None,
        help="export a seeded untrained model (pipeline checks)",
    )
    ap.add_argument(
        "--siamese3d-from",
        type=Path,
        default=None,
        help="take the 3D Siamese branch from this checkpoint instead (e.g. an ablation's "
        "PointNet beside --checkpoint's RPN)",
    )
    ap.add_argument("--config", type=Path, default=None)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument(
        "--link-identical",
        type=Path,
        default=None,
        metavar="DIR",
        help="replace every written file that is byte-identical to DIR's by a relative link to it "
        "(an ablation beside the bundled models keeps only what differs)",
    )
    a = ap.parse_args(argv)
    cfg = load_config(a.config)
    extra: dict[str, Any] = {}
    if a.checkpoint is not None:
        st = torch.load(a.checkpoint, map_location="cpu", weights_only=False)
        meta = st["meta"]
        # The class's own [classes.<Class>] settings, as the tracker will read them.
        cfg = load_config(a.config, meta.get("class"))
        cfg = replace(
            cfg, siamese3d=replace(cfg.siamese3d, points=meta.get("points", cfg.siamese3d.points))
        )
        model = DoubleSiamese(cfg, meta["width"])
        model.load_state_dict(st["model"])
        if a.siamese3d_from is not None:
            extra["siamese3d_from"] = take_siamese3d(model, a.siamese3d_from, meta)
        root = Path(meta["data"])
        extra |= {
            "training": portable_paths(meta),
            "step": st["step"],
            "validation": st.get("val"),
            "data_fingerprint": dataset_fingerprint(
                root, meta["train_scenes"] + meta["val_scenes"]
            ),
        }
    elif a.untrained_width is not None:
        torch.manual_seed(0)
        model = DoubleSiamese(cfg, a.untrained_width)
        extra = {"training": None, "note": "untrained: pipeline check only"}
    else:
        ap.error("give --checkpoint or --untrained-width")
    if a.siamese3d_from is not None and a.checkpoint is None:
        ap.error("--siamese3d-from goes with --checkpoint")
    m = export(model, cfg, a.out, extra)
    if a.link_identical is not None:
        linked = link_identical(a.out, a.link_identical)
        print(f"{len(linked)} files linked to {a.link_identical}: {', '.join(linked)}")
    print(
        json.dumps(
            {
                k: {"bytes": g["bytes"], "within_25MB": g["within_25MB"]}
                for k, g in m["graphs"].items()
            }
        )
    )
    print("ORT vs PyTorch max abs diff:", m["ort_vs_torch_max_abs_diff"])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
