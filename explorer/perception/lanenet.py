"""A LaneNet-style lane-marking segmentation network, in plain torch.

LaneNet (Neven et al., 2018) is an encoder-decoder (ENet) with a binary segmentation branch
(marking / not marking) and an instance-embedding branch; a curve fit and a bird's-eye warp
follow. This network keeps the segmentation part at a size two CPU cores can train: an
encoder of strided and dilated 3x3 convolutions (with batch norm) and a U-Net decoder with
skip connections, ending in one logit per input pixel. The instance grouping that LaneNet
learns is done geometrically on the ground plane instead (``lane_geometry``): lane
boundaries are parallel lines, so grouping by lateral offset is exact for straight roads.

Input: ``(N, 3, H, W)`` float in [0, 1] (H, W multiples of 8; default 128 x 256).
Output: ``(N, 1, H, W)`` logits of "this pixel is lane marking".
"""

from __future__ import annotations

import torch
from torch import nn


def _conv(cin: int, cout: int, *, stride: int = 1, dilation: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, 3, stride=stride, padding=dilation, dilation=dilation, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
    )


class _Residual(nn.Module):
    """Two 3x3 convolutions (the second dilated) with an identity shortcut."""

    def __init__(self, channels: int, dilation: int) -> None:
        super().__init__()
        self.a = _conv(channels, channels)
        self.b = nn.Sequential(
            nn.Conv2d(channels, channels, 3, padding=dilation, dilation=dilation, bias=False),
            nn.BatchNorm2d(channels),
        )
        self.relu = nn.ReLU(inplace=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.relu(x + self.b(self.a(x)))


class LaneNet(nn.Module):
    """Binary lane-marking segmentation (encoder 1/2, 1/4, 1/8 + U-Net decoder).

    Args:
        widths: channels at 1/2, 1/4 and 1/8 resolution.
        dilations: dilation of the residual blocks at 1/8 resolution (context along the
            road without further down-sampling, as ENet's dilated bottlenecks).
        head: channels of the full-resolution head (default: ``widths[0] // 2``).
    """

    def __init__(
        self,
        widths: tuple[int, int, int] = (16, 32, 64),
        dilations: tuple[int, ...] = (2, 4, 8),
        head: int | None = None,
    ) -> None:
        super().__init__()
        w1, w2, w3 = (int(w) for w in widths)
        self.widths = (w1, w2, w3)
        self.dilations = tuple(int(d) for d in dilations)
        self.enc1 = nn.Sequential(_conv(3, w1, stride=2), _conv(w1, w1))
        self.enc2 = nn.Sequential(_conv(w1, w2, stride=2), _conv(w2, w2))
        self.enc3 = nn.Sequential(
            _conv(w2, w3, stride=2), *[_Residual(w3, d) for d in self.dilations]
        )
        self.up3 = nn.Sequential(
            nn.Upsample(scale_factor=2, mode="bilinear", align_corners=False), _conv(w3, w2)
        )
        self.dec2 = _conv(2 * w2, w2)
        self.up2 = nn.Sequential(
            nn.Upsample(scale_factor=2, mode="bilinear", align_corners=False), _conv(w2, w1)
        )
        self.dec1 = _conv(2 * w1, w1)
        self.up1 = nn.Upsample(scale_factor=2, mode="bilinear", align_corners=False)
        h = int(head) if head else max(4, w1 // 2)
        self.head_width = h
        self.head = nn.Sequential(_conv(w1 + 3, h), nn.Conv2d(h, 1, 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        e1 = self.enc1(x)
        e2 = self.enc2(e1)
        e3 = self.enc3(e2)
        d2 = self.dec2(torch.cat([self.up3(e3), e2], dim=1))
        d1 = self.dec1(torch.cat([self.up2(d2), e1], dim=1))
        return self.head(torch.cat([self.up1(d1), x], dim=1))
