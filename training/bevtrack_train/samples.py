"""Training samples (numpy): for a tracklet frame, the search and model rasters, 48 sampled
anchors with labels and regression targets, their 3D candidate shapes with Gaussian similarity
targets, and the tracklet's model shape.

A sample is a pure function of (seed, sample key): the trainer can resume exactly.
- Reference ("previous") box: the current GT box moved in its own frame by a Gaussian offset
  ([train] search_offset_std: m, m, deg), as Open3DSOT's search sampling
  (docs/protocol.md#training-samples).
- Model raster: the GT shapes (crop at [tracker] crop_scale, canonical) of up to
  [train] template_frames earlier frames, concatenated (aggregation "all" over the known past),
  capped at [tracker] model_max_points.
- 3D model shape: the concatenation of all GT shapes of the tracklet (paper §3.3).
- 3D candidates: the boxes of the 48 sampled anchors, plus [train] jitter_candidates boxes drawn
  around the GT with Gaussian offsets ([train] jitter_std: m, m, deg). The anchors alone sit on
  the RPN's coarse grid; the jittered ones teach the scorer the sub-cell offsets that regressed
  proposals and dense samplers present at test time.
- Current frames whose GT shape holds fewer than [train] min_points points are not drawn.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from tqdm import tqdm

from .anchors import Anchors, anchor_ious, make_anchors, sample_anchors
from .bev import model_bev, search_bev
from .config import Config
from .geometry import Box
from .kitti import Dataset, Tracklet
from .shapes import crop_canonical, resample, similarity_target

F32 = npt.NDArray[np.float32]


@dataclass
class TrackletShapes:
    tracklet: Tracklet
    shapes: list[F32]  # canonical GT shape per frame
    full: F32  # concatenation of all of them (the 3D model shape)


class SampleSource:
    """Tracklets of some scenes with their GT shapes, and the drawable (tracklet, frame) pairs."""

    def __init__(
        self,
        ds: Dataset,
        scenes: list[int],
        cls: str,
        cfg: Config,
        progress: bool = True,
        rasters: bool = True,
        shapes: bool = True,
    ):
        """`rasters=False` leaves out the BEV rasters (training the 3D branch alone);
        `shapes=False` leaves out the 3D candidate and model shapes (training the RPN alone)."""
        self.ds = ds
        self.rasters = rasters
        self.shapes = shapes
        self.cfg = cfg
        self.anchors: Anchors = make_anchors(cfg.rpn, cfg.bev)
        tracklets = [t for t in ds.tracklets(scenes, cls) if len(t.frames) >= 2]
        scale = cfg.tracker.crop_scale
        shapes: dict[int, list[F32]] = {i: [] for i in range(len(tracklets))}
        by_frame: dict[tuple[int, int], list[tuple[int, Box]]] = {}
        for i, t in enumerate(tracklets):
            for f in t.frames:
                by_frame.setdefault((t.scene, f.frame), []).append((i, f.box))
        for (scene, frame), users in tqdm(
            sorted(by_frame.items()), desc="GT shapes", disable=not progress, leave=False
        ):
            pts = ds.load_points(scene, frame)
            for i, box in users:
                shapes[i].append(crop_canonical(pts, box, scale))
        self.items: list[TrackletShapes] = []
        self.keys: list[tuple[int, int]] = []
        for i, t in enumerate(tracklets):
            full = np.concatenate(shapes[i]) if shapes[i] else np.zeros((0, 3), np.float32)
            self.items.append(TrackletShapes(t, shapes[i], full))
            for fi in range(1, len(t.frames)):
                if shapes[i][fi].shape[0] >= cfg.train.min_points:
                    self.keys.append((len(self.items) - 1, fi))
        if not self.keys:
            raise ValueError(
                f"no training frames: scenes {scenes} class {cls} hold no tracklet frame with "
                f">= {cfg.train.min_points} points"
            )

    def __len__(self) -> int:
        return len(self.keys)

    def sample(self, rng: np.random.Generator) -> dict[str, np.ndarray]:
        cfg = self.cfg
        ti, fi = self.keys[int(rng.integers(len(self.keys)))]
        item = self.items[ti]
        gt = item.tracklet.frames[fi].box
        pts = self.ds.load_points(item.tracklet.scene, item.tracklet.frames[fi].frame)
        sx, sy, syaw = cfg.train.search_offset_std
        ref = gt.offset(
            float(rng.normal(0, sx)),
            float(rng.normal(0, sy)),
            0.0,
            math.radians(rng.normal(0, syaw)),
        )
        past = item.shapes[max(0, fi - cfg.train.template_frames) : fi]
        model_pc = np.concatenate(past)
        cap = cfg.tracker.model_max_points
        # Drawn with or without rasters, so that both kinds of run see the same random stream.
        if model_pc.shape[0] > cap:
            model_pc = model_pc[rng.choice(model_pc.shape[0], cap, replace=False)]
        rasters: dict[str, np.ndarray] = {}
        if self.rasters:
            rasters["search_bev"] = search_bev(pts, ref, cfg.bev)
            rasters["model_bev"] = model_bev(model_pc, cfg.bev)
        gx, gy, _, gyaw = ref.offset_to(gt)
        gt_local = (gx, gy, gyaw)
        ious = anchor_ious(self.anchors, gt_local, gt.l, gt.w)
        s = sample_anchors(ious, self.anchors, gt_local, gt.l, gt.w, cfg.rpn, rng)
        rpn_fields = {
            "anchor_index": s.index,
            "cls_label": s.label,
            "positive": s.positive,
            "reg_target": s.reg_target,
            "gt_local": np.array(gt_local, dtype=np.float64),
            "size_lw": np.array([gt.l, gt.w], dtype=np.float64),
        }
        if not self.shapes:
            # Nothing below feeds the RPN, and each sample has its own generator, so the RPN
            # fields stay those of a run that builds the shapes.
            return rasters | rpn_fields
        boxes = [
            ref.offset(
                float(self.anchors.x[a]), float(self.anchors.y[a]), 0.0, float(self.anchors.yaw[a])
            )
            for a in s.index
        ]
        jx, jy, jyaw = cfg.train.jitter_std
        boxes += [
            gt.offset(
                float(rng.normal(0, jx)),
                float(rng.normal(0, jy)),
                0.0,
                math.radians(rng.normal(0, jyaw)),
            )
            for _ in range(cfg.train.jitter_candidates)
        ]
        # Pre-crop the frame to the candidates' reach before the per-candidate crops.
        reach = max(math.hypot(b.x - ref.x, b.y - ref.y) for b in boxes)
        reach += 0.5 * cfg.tracker.crop_scale * math.hypot(gt.l, gt.w, gt.h)
        near = pts[np.hypot(pts[:, 0] - ref.x, pts[:, 1] - ref.y) <= reach + 0.1]
        n = cfg.siamese3d.points
        cands = np.zeros((len(boxes), n, 3), dtype=np.float32)
        target = np.zeros(len(boxes), dtype=np.float32)
        dist = np.zeros(len(boxes), dtype=np.float64)
        for k, cand in enumerate(boxes):
            cands[k] = resample(crop_canonical(near, cand, cfg.tracker.crop_scale), n, rng)
            target[k] = similarity_target(
                gt, cand, cfg.siamese3d.target_sigma, cfg.siamese3d.target_yaw_scale_deg
            )
            dist[k] = math.hypot(cand.x - gt.x, cand.y - gt.y)
        return (
            rasters
            | rpn_fields
            | {
                "cand_points": cands,
                "sim_target": target,
                "cand_dist_m": dist,
                "model_points": resample(item.full, n, rng),
            }
        )

    def batch(self, seed: int, stream: int, index: int, batch_size: int) -> dict[str, np.ndarray]:
        """Batch `index` of stream `stream` (0 = train, 1 = val): deterministic in its arguments."""
        out: dict[str, list[np.ndarray]] = {}
        for b in range(batch_size):
            rng = np.random.default_rng([seed, stream, index, b])
            for k, v in self.sample(rng).items():
                out.setdefault(k, []).append(v)
        return {k: np.stack(v) for k, v in out.items()}
