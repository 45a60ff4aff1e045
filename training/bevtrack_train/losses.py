"""The training losses, paper Eq. 1–4."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from .config import OptimConfig


def gather_anchors(
    cls: torch.Tensor, reg: torch.Tensor, index: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """cls (B, K, S, S), reg (B, 2K, S, S), index (B, M) anchor ids a = k·S² + i·S + j →
    logits (B, M) and regressions (B, M, 2)."""
    b, k = cls.shape[:2]
    logits = cls.reshape(b, -1).gather(1, index)
    r = reg.reshape(b, k, 2, -1).permute(0, 1, 3, 2).reshape(b, -1, 2)
    return logits, r.gather(1, index[..., None].expand(-1, -1, 2))


def chamfer_sum(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Eq. 3 per sample: Σ_a min_b |a − b|² + Σ_b min_a |a − b|², (B, N, 3) × (B, M, 3) → (B,)."""
    d = torch.cdist(a, b).square()
    return d.min(dim=2).values.sum(dim=1) + d.min(dim=1).values.sum(dim=1)


def rpn_loss(
    out: dict[str, torch.Tensor], batch: dict[str, torch.Tensor], opt: OptimConfig
) -> dict[str, torch.Tensor]:
    """Eq. 1: BCE over the sampled anchors, Smooth-L1 over the positives."""
    logits, reg = gather_anchors(out["cls"], out["reg"], batch["anchor_index"])
    l_cls = F.binary_cross_entropy_with_logits(logits, batch["cls_label"])
    pos = batch["positive"]
    if pos.any():
        l_reg = F.smooth_l1_loss(reg[pos], batch["reg_target"][pos], beta=1.0)
    else:
        l_reg = reg.sum() * 0.0
    total = opt.lambda_cls * l_cls + opt.lambda_reg * l_reg
    return {"loss": total, "cls": l_cls, "reg": l_reg}


def siamese3d_loss(
    out: dict[str, torch.Tensor], batch: dict[str, torch.Tensor], opt: OptimConfig
) -> dict[str, torch.Tensor]:
    """Eq. 2 + Eq. 3: similarity regression and shape completion, plus the optional ranking term."""
    l_tr = F.mse_loss(out["sim"], batch["sim_target"])
    l_comp = chamfer_sum(out["completion"], batch["model_points"]).mean()
    l_rank = rank_loss(out["sim"], batch["sim_target"], opt)
    total = opt.lambda_tr * l_tr + opt.lambda_comp * l_comp + opt.lambda_rank * l_rank
    return {"loss": total, "tr": l_tr, "comp": l_comp, "rank": l_rank}


def rank_loss(sim: torch.Tensor, sim_target: torch.Tensor, opt: OptimConfig) -> torch.Tensor:
    """Cross-entropy between softmax(sim / T) over a frame's candidates and q ∝ ρ^k, Eq. 2's
    Gaussian target narrowed √k times: (B, M) → ()."""
    q = F.softmax(opt.rank_sharpen * sim_target.clamp_min(1e-30).log(), dim=1)
    return -(q * F.log_softmax(sim / opt.rank_temperature, dim=1)).sum(dim=1).mean()


def total_loss(
    out: dict[str, torch.Tensor], batch: dict[str, torch.Tensor], opt: OptimConfig
) -> dict[str, torch.Tensor]:
    """Eq. 4. Φ2D and Φ3D share no weights, so each term only trains its own branch."""
    rpn = rpn_loss(out, batch, opt)
    s3d = siamese3d_loss(out, batch, opt)
    return rpn | s3d | {"loss": rpn["loss"] + s3d["loss"]}
