"""The double Siamese network (torch): AlexNet-style BEV backbone Φ2D with a SiamRPN head, and
the SC3D PointNet Φ3D with a shape-completion decoder.

Served as three graphs (see export.py): the template branch (model raster → correlation
kernels, once per model update), the search branch (search raster + kernels → cls, reg, per
frame) and the PointNet encoder (points → embedding, for candidates and model).

Correlation is SiamRPN's "up-channel" form, written as patches × kernels (a batched matrix
product) instead of a grouped convolution, so the exported graph keeps a dynamic batch.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from .config import Config


def _w(c: int, width: float) -> int:
    return max(8, int(round(c * width)))


def _norm(c: int) -> nn.GroupNorm:
    # GroupNorm, not BatchNorm: the shared backbone sees template and search rasters in separate
    # passes, so BatchNorm's running statistics (a mix of both) would not match either at eval
    # time (measured: validation RPN recall collapsed from 1.0 in batch-statistics mode to 0).
    return nn.GroupNorm(math.gcd(c, 8), c)


class Backbone(nn.Module):
    """AlexNet as SiamRPN uses it: 127 px → 6×6, 255 px → 22×22, 256·width channels."""

    def __init__(self, in_channels: int, width: float):
        super().__init__()
        c1, c2, c3, c4, c5 = (_w(c, width) for c in (96, 256, 384, 384, 256))
        self.out_channels = c5
        self.features = nn.Sequential(
            nn.Conv2d(in_channels, c1, 11, stride=2), _norm(c1), nn.ReLU(inplace=True),
            nn.MaxPool2d(3, 2),
            nn.Conv2d(c1, c2, 5), _norm(c2), nn.ReLU(inplace=True),
            nn.MaxPool2d(3, 2),
            nn.Conv2d(c2, c3, 3), _norm(c3), nn.ReLU(inplace=True),
            nn.Conv2d(c3, c4, 3), _norm(c4), nn.ReLU(inplace=True),
            nn.Conv2d(c4, c5, 3), _norm(c5),
        )  # fmt: skip

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.features(x)


class BevSiameseRpn(nn.Module):
    def __init__(self, cfg: Config, width: float):
        super().__init__()
        self.k = cfg.rpn.anchor_count
        self.score_size = cfg.rpn.score_size
        self.backbone = Backbone(cfg.bev.channels, width)
        c = self.backbone.out_channels
        self.c = c
        self.cls_kernel = nn.Conv2d(c, self.k * c, 3)
        self.reg_kernel = nn.Conv2d(c, 2 * self.k * c, 3)
        self.cls_search = nn.Conv2d(c, c, 3)
        self.reg_search = nn.Conv2d(c, c, 3)
        self.reg_adjust = nn.Conv2d(2 * self.k, 2 * self.k, 1)

    def template(self, model_bev: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Model raster (B, C_in, 127, 127) → kernels (B, K, c·t²) and (B, 2K, c·t²)."""
        f = self.backbone(model_bev)
        b = f.shape[0]
        cls = self.cls_kernel(f)
        reg = self.reg_kernel(f)
        t2 = cls.shape[-1] * cls.shape[-2]
        return cls.reshape(b, self.k, self.c * t2), reg.reshape(b, 2 * self.k, self.c * t2)

    def _correlate(self, x: torch.Tensor, kernel: torch.Tensor) -> torch.Tensor:
        s = self.score_size
        t = x.shape[-1] - s + 1
        patches = torch.stack(
            [x[:, :, u : u + s, v : v + s] for u in range(t) for v in range(t)], dim=2
        )  # (B, c, t², s, s), ordered like the kernel's (c, u, v) flattening
        patches = patches.reshape(x.shape[0], -1, s * s)
        # Scaled by 1/sqrt(fan-in) so that logits start near unit size when trained from scratch.
        out = torch.bmm(kernel, patches) * (float(patches.shape[1]) ** -0.5)
        return out.reshape(x.shape[0], kernel.shape[1], s, s)

    def search(
        self, search_bev: torch.Tensor, cls_kernel: torch.Tensor, reg_kernel: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Search raster (B, C, 255, 255), kernels → cls logits (B, K, S, S), reg (B, 2K, S, S)"""
        f = self.backbone(search_bev)
        cls = self._correlate(self.cls_search(f), cls_kernel)
        reg = self.reg_adjust(self._correlate(self.reg_search(f), reg_kernel))
        return cls, reg

    def forward(
        self, model_bev: torch.Tensor, search_bev: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        ck, rk = self.template(model_bev)
        return self.search(search_bev, ck, rk)


class PointNetEncoder(nn.Module):
    """SC3D's 3-layer shared MLP with max pooling: (B, N, 3) → (B, E).

    The shared MLP is written as Linear layers over all B·N points (the same maths as SC3D's
    kernel-1 Conv1d), about 1.6× faster to train on CPU."""

    def __init__(self, widths: tuple[int, ...]):
        super().__init__()
        layers: list[nn.Module] = []
        c_in = 3
        for i, c in enumerate(widths):
            layers += [nn.Linear(c_in, c), nn.BatchNorm1d(c)]
            if i < len(widths) - 1:
                layers.append(nn.ReLU(inplace=True))
            c_in = c
        self.mlp = nn.Sequential(*layers)
        self.out_dim = widths[-1]

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        b, n = points.shape[0], points.shape[1]
        h = self.mlp(points.reshape(b * n, points.shape[2]))
        return h.reshape(b, n, self.out_dim).amax(dim=1)


class PointDecoder(nn.Module):
    def __init__(self, embed: int, hidden: int, points: int):
        super().__init__()
        self.points = points
        self.net = nn.Sequential(
            nn.Linear(embed, hidden), nn.ReLU(inplace=True), nn.Linear(hidden, points * 3)
        )

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return self.net(z).reshape(z.shape[0], self.points, 3)


class Siamese3d(nn.Module):
    def __init__(self, cfg: Config):
        super().__init__()
        s = cfg.siamese3d
        self.encoder = PointNetEncoder(s.encoder_widths)
        self.decoder = PointDecoder(self.encoder.out_dim, s.decoder_hidden, s.points)

    def forward(self, cand: torch.Tensor, model: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """cand (B, M, N, 3), model (B, N, 3) → cosine similarities (B, M) and the model
        completion (B, N, 3)."""
        b, m = cand.shape[:2]
        # One encoder pass over candidates and models together: BatchNorm then normalises both
        # with the same statistics in training, the ones its running averages track for eval.
        z = self.encoder(torch.cat([cand.reshape(b * m, *cand.shape[2:]), model], dim=0))
        zc = z[: b * m].reshape(b, m, -1)
        zm = z[b * m :]
        sim = F.cosine_similarity(zc, zm[:, None, :], dim=2)
        return sim, self.decoder(zm)


def branch_state(state: dict[str, torch.Tensor], branch: str) -> dict[str, torch.Tensor]:
    """The weights of one branch ("rpn", "siamese3d") of a DoubleSiamese state dict, keyed as
    the branch module itself names them."""
    prefix = branch + "."
    return {k[len(prefix) :]: v for k, v in state.items() if k.startswith(prefix)}


class DoubleSiamese(nn.Module):
    def __init__(self, cfg: Config, width: float):
        super().__init__()
        self.width = width
        self.rpn = BevSiameseRpn(cfg, width)
        self.siamese3d = Siamese3d(cfg)
