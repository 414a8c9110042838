"""The road-similarity network: a small U-Net trained on image reconstruction (paper §III-C, Fig. 6).

The paper takes per-pixel features from the second-to-last decoder layer (500x500x64 for a 500x500 BEV).
Here the last decoder stage is that feature layer: it runs at full input resolution and outputs
`UNetConfig.feature_channels` (64) channels after a ReLU; a 1x1 convolution (the last layer) maps them back to
the 3 reconstructed image channels. The feature stage is a 3x3 convolution to `channels[0]*2` channels
followed by a 1x1 expansion to 64 channels, so that the 64-channel layer costs 1x1 arithmetic at full
resolution (a full 3x3 conv to 64 channels would cost ~4x the whole rest of the network on the CPU).

This module imports torch; `import simimap.similarity` does not (see its __init__).
"""

from __future__ import annotations

import torch
from torch import nn

from simimap.similarity.config import UNetConfig


def _block(c_in: int, c_out: int) -> nn.Sequential:
    """Two 3x3 conv + BatchNorm-free ReLU (no BatchNorm: inference on one image must match training stats)."""
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, 3, padding=1, padding_mode="replicate"),
        nn.ReLU(inplace=True),
        nn.Conv2d(c_out, c_out, 3, padding=1, padding_mode="replicate"),
        nn.ReLU(inplace=True),
    )


class UNet(nn.Module):
    """U-Net for reconstruction. forward(x) -> (reconstruction, features).

    x: (B, 3, H, W) float32 normalized image (see features.normalize_image); H, W multiples of
    `cfg.downsample_factor`. Returns reconstruction (B, 3, H, W) and features (B, F, H, W), F = 64, taken
    after the ReLU of the second-to-last layer (paper §V: "second-to-last layer of the decoder").
    """

    def __init__(self, cfg: UNetConfig) -> None:
        super().__init__()
        if len(cfg.channels) < 2:
            raise ValueError(f"UNetConfig.channels needs at least 2 levels, got {cfg.channels}")
        self.cfg = cfg
        ch = cfg.channels
        self.enc = nn.ModuleList(
            [_block(cfg.in_channels, ch[0])] + [_block(ch[i - 1], ch[i]) for i in range(1, len(ch))]
        )
        self.pool = nn.MaxPool2d(2)
        # decoder levels len-2 .. 1 (the full-resolution level 0 is the feature stage below)
        self.up = nn.ModuleList(
            [nn.ConvTranspose2d(ch[i], ch[i - 1], 2, stride=2) for i in range(len(ch) - 1, 0, -1)]
        )
        self.dec = nn.ModuleList([_block(2 * ch[i - 1], ch[i - 1]) for i in range(len(ch) - 1, 1, -1)])
        mid = 2 * ch[0]
        self.feature = nn.Sequential(
            nn.Conv2d(2 * ch[0], mid, 3, padding=1, padding_mode="replicate"),
            nn.ReLU(inplace=True),
            nn.Conv2d(mid, cfg.feature_channels, 1),
            nn.ReLU(inplace=True),
        )
        self.head = nn.Conv2d(cfg.feature_channels, cfg.in_channels, 1)

    def encode_decode(self, x: torch.Tensor) -> torch.Tensor:
        """(B,3,H,W) -> (B,F,H,W) features only (inference path, skips the reconstruction head)."""
        f = self.cfg.downsample_factor
        if x.shape[-1] % f or x.shape[-2] % f:
            raise ValueError(
                f"input size {tuple(x.shape[-2:])} is not a multiple of {f}; pad it (features.py does)"
            )
        skips = []
        h = x
        for i, enc in enumerate(self.enc):
            h = enc(h if i == 0 else self.pool(h))
            skips.append(h)
        h = skips[-1]
        n = len(self.enc)
        for j, up in enumerate(self.up):
            level = n - 2 - j
            h = torch.cat([up(h), skips[level]], dim=1)
            h = self.dec[j](h) if level > 0 else self.feature(h)
        return h

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        feats = self.encode_decode(x)
        return self.head(feats), feats
