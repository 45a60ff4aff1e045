"""How a data set's occlusion labels follow the camera's view of its labelled boxes.

For every Car/Van/Pedestrian/Cyclist label row, rays from the camera through a 14 x 14 grid on
its 2D box meet the frame's labelled 3D boxes (DontCare and scenery have none); the visible
fraction is the share of the rays meeting the object that meet it first, over the whole box and
over its part below `--cut` metres above its bottom. Prints, per class, the share of boxes with
occluded >= 2 in bins of each fraction (docs/simulator.md#occlusion-of-tall-objects).

    python scripts/occlusion_by_body.py ../shared/data/kitti-tracking-labels/training
    python scripts/occlusion_by_body.py out/sim/training
"""

from __future__ import annotations

import argparse
import collections
from pathlib import Path

import numpy as np

CLASSES = ("Car", "Van", "Pedestrian", "Cyclist")
BINS = ((0.0, 0.2), (0.2, 0.4), (0.4, 0.5), (0.5, 0.6), (0.6, 0.8), (0.8, 1.01))
GRID = 14


def read_p2(path: Path) -> np.ndarray:
    for line in path.read_text().splitlines():
        if line.startswith("P2"):
            return np.array([float(v) for v in line.split()[1:13]]).reshape(3, 4)
    raise SystemExit(f"{path}: no P2 line; pass a KITTI tracking calib folder")


def read_rows(root: Path) -> list[dict]:
    rows = []
    for f in sorted((root / "label_02").glob("*.txt")):
        seq = int(f.stem)
        for line in f.read_text().splitlines():
            p = line.split()
            if len(p) < 17 or p[2] == "DontCare":
                continue
            rows.append(
                {
                    "seq": seq,
                    "frame": int(p[0]),
                    "cls": p[2],
                    "occ": int(float(p[4])),
                    "bb": [float(v) for v in p[6:10]],
                    "hwl": np.array([float(v) for v in p[10:13]]),
                    "xyz": np.array([float(v) for v in p[13:16]]),
                    "ry": float(p[16]),
                }
            )
    return rows


def box_hits(dirs: np.ndarray, box: dict) -> tuple[np.ndarray, np.ndarray]:
    """Ray parameter of each ray's entry into the box (inf: missed) and its height above the
    box bottom there; rays start at the camera origin (cam0 rectified frame)."""
    h, w, l = box["hwl"]
    centre = box["xyz"] - np.array([0.0, h / 2, 0.0])
    c, s = np.cos(box["ry"]), np.sin(box["ry"])
    rot = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    o = (-centre) @ rot
    d = dirs @ rot
    half = np.array([l / 2, h / 2, w / 2])
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (-half - o) / d
        t2 = (half - o) / d
    t_in = np.nanmax(np.minimum(t1, t2), axis=1)
    t_out = np.nanmin(np.maximum(t1, t2), axis=1)
    t = np.where((t_out >= t_in) & (t_out > 0), np.maximum(t_in, 0.0), np.inf)
    height = h / 2 - (o[1] + np.where(np.isfinite(t), t, 0.0) * d[:, 1])
    return t, height


def visible_fractions(
    rows: list[dict], root: Path, cut: float
) -> list[tuple[str, int, float, float]]:
    frames: dict[tuple[int, int], list[dict]] = collections.defaultdict(list)
    for r in rows:
        frames[(r["seq"], r["frame"])].append(r)
    p2 = {seq: read_p2(root / "calib" / f"{seq:04d}.txt") for seq in {r["seq"] for r in rows}}
    out = []
    for r in rows:
        if r["cls"] not in CLASSES:
            continue
        p = p2[r["seq"]]
        x1, y1, x2, y2 = r["bb"]
        u, v = np.meshgrid(np.linspace(x1, x2, GRID + 2)[1:-1], np.linspace(y1, y2, GRID + 2)[1:-1])
        dirs = np.stack(
            [
                (u.ravel() - p[0, 2]) / p[0, 0],
                (v.ravel() - p[1, 2]) / p[1, 1],
                np.ones(GRID * GRID),
            ],
            1,
        )
        t0, height = box_hits(dirs, r)
        mine = np.isfinite(t0)
        if not mine.any():
            continue
        blocked = np.zeros(len(dirs), bool)
        for o in frames[(r["seq"], r["frame"])]:
            if o is not r:
                blocked |= box_hits(dirs, o)[0] < t0 - 0.05
        seen = mine & ~blocked
        low = mine & (height < cut)
        v_low = seen[low].sum() / low.sum() if low.any() else np.nan
        out.append((r["cls"], r["occ"], seen[mine].sum() / mine.sum(), v_low))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("root", type=Path, help="folder holding label_02/ and calib/")
    ap.add_argument("--cut", type=float, default=1.5, help="lower-body height (m)")
    args = ap.parse_args()
    fractions = visible_fractions(read_rows(args.root), args.root, args.cut)
    for k, name in ((2, "whole box"), (3, f"below {args.cut} m")):
        print(
            f"visible fraction of the {name}: per bin, share of boxes / share of them occluded >= 2"
        )
        for cls in CLASSES:
            sel = [f for f in fractions if f[0] == cls and f[1] < 3 and not np.isnan(f[k])]
            if not sel:
                continue
            v = np.array([f[k] for f in sel])
            heavy = np.array([f[1] >= 2 for f in sel])
            cells = []
            for a, b in BINS:
                m = (v >= a) & (v < b)
                share = heavy[m].mean() if m.any() else float("nan")
                cells.append(f"{a:.1f}-{min(b, 1.0):.1f}: {m.mean():.2f} / {share:.2f}")
            print(
                f"  {cls:10s} occ>=2 {heavy.mean():.2f}, v<0.4 {np.mean(v < 0.4):.2f} | "
                + " | ".join(cells)
            )


if __name__ == "__main__":
    main()
