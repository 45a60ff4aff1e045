"""The double Siamese network (torch): AlexNet-style BEV backbone Φ2D with a SiamRPN head, and
the SC3D PointNet Φ3D with a shape-completion decoder.

Served as three graphs (see export.py): the template branch (model raster → correlation
kernels, once per model update), the search branch (search raster + kernels → cls, reg, per
frame) and the PointNet encoder (points → embedding, for candidates and model).

Correlation is SiamRPN's "up-channel" form, written as patches × kernels (a batched matrix
product) instead of a grouped convolution, so the exported graph keeps a dynamic batch.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .config import Config


def _w(c: int, width: float) -> int:
    return max(8, int(round(c * width)))


class Backbone(nn.Module):
    """SiamRPN's AlexNet cut for a CPU: 127 px -> 22x22 and 63 px -> 6x6 at a total stride of 4,
    256·width channels.

    The rasters have half the paper's resolution (7.9 cm pixels, config [bev]), so a 5x5 stem of
    stride 2 and one pooling reach the same 31 cm feature spacing as the paper's 11x11 stem and
    two poolings at 3.9 cm; the search branch costs 0.32 GFLOP at width 0.25 instead of 2.7 at
    width 0.5 (docs/performance.md has the profile).

    The convolutions are shared between the template and the search branch, but each branch has
    its own BatchNorm layers: one BatchNorm for both would keep running statistics of a mix of
    127 px and 63 px rasters that match neither at eval time (with GroupNorm instead, measured
    earlier, nothing folds and normalisation cost 5-8 % of the search graph). Each exported
    graph is one branch, so its BatchNorms fold into its convolutions (export.py)."""

    BRANCHES = ("template", "search")

    def __init__(self, in_channels: int, width: float):
        super().__init__()
        c1, c2, c3, c4, c5 = (_w(c, width) for c in (96, 256, 384, 384, 256))
        self.out_channels = c5
        # (in, out, kernel, stride) per convolution; the pooling follows the first.
        shapes = ((in_channels, c1, 5, 2), (c1, c2, 3, 1), (c2, c3, 3, 1), (c3, c4, 3, 1),
                  (c4, c5, 3, 1))  # fmt: skip
        self.convs = nn.ModuleList(nn.Conv2d(i, o, k, stride=s) for i, o, k, s in shapes)
        self.pool = nn.MaxPool2d(3, 2)
        self.norms = nn.ModuleDict(
            {b: nn.ModuleList(nn.BatchNorm2d(o) for _, o, _, _ in shapes) for b in self.BRANCHES}
        )

    def forward(self, x: torch.Tensor, branch: str) -> torch.Tensor:
        norms = self.norms[branch]
        last = len(self.convs) - 1
        for i, (conv, norm) in enumerate(zip(self.convs, norms, strict=True)):
            x = norm(conv(x))
            if i < last:
                x = torch.relu(x)
            if i == 0:
                x = self.pool(x)
        return x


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
        """Model raster (B, C_in, M, M) → kernels (B, K, c·t²) and (B, 2K, c·t²)."""
        f = self.backbone(model_bev, "template")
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
        """Search raster (B, C, S, S), kernels → cls logits (B, K, S, S), reg (B, 2K, S, S)"""
        f = self.backbone(search_bev, "search")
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
