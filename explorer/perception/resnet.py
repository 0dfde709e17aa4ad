"""A ResNet-18-style regression network (CropFollow's perception), in plain torch.

ResNet-18 (He et al., 2016) is a stem, four stages of two BasicBlocks each ([2, 2, 2, 2]),
global average pooling and a linear layer. CropFollow (Sivakumar et al., 2021) puts a
ResNet-18 on the robot's camera image and regresses the heading and the lateral position
between the rows. This module keeps the layout exactly (BasicBlocks [2, 2, 2, 2], stride 2
at the start of stages 2-4, projection shortcuts where the shape changes) with narrower
stages (default 16, 32, 64, 128 instead of 64, 128, 256, 512) and a 3x3 stride-2 stem
without max pooling, so that it trains on two CPU cores on small images.

Input: ``(N, 3, H, W)`` float in [0, 1]. Output: ``(N, outputs)`` (normalised targets).
"""

from __future__ import annotations

import torch
from torch import nn


class BasicBlock(nn.Module):
    """Two 3x3 convolutions with batch norm and a shortcut (a 1x1 projection if needed)."""

    def __init__(self, cin: int, cout: int, stride: int = 1) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride=stride, padding=1, bias=False)
        self.bn1 = nn.BatchNorm2d(cout)
        self.conv2 = nn.Conv2d(cout, cout, 3, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(cout)
        self.relu = nn.ReLU(inplace=True)
        self.shortcut: nn.Module = nn.Identity()
        if stride != 1 or cin != cout:
            self.shortcut = nn.Sequential(
                nn.Conv2d(cin, cout, 1, stride=stride, bias=False), nn.BatchNorm2d(cout)
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + self.shortcut(x))


class ResNet18(nn.Module):
    """ResNet-18 layout ([2, 2, 2, 2] BasicBlocks) with configurable stage widths.

    Args:
        widths: channels of the four stages.
        outputs: size of the regression output.
        blocks: BasicBlocks per stage (ResNet-18: 2, 2, 2, 2).
    """

    def __init__(
        self,
        widths: tuple[int, int, int, int] = (16, 32, 64, 128),
        outputs: int = 2,
        blocks: tuple[int, int, int, int] = (2, 2, 2, 2),
    ) -> None:
        super().__init__()
        widths = tuple(int(w) for w in widths)
        self.widths = widths
        self.stem = nn.Sequential(
            nn.Conv2d(3, widths[0], 3, stride=2, padding=1, bias=False),
            nn.BatchNorm2d(widths[0]),
            nn.ReLU(inplace=True),
        )
        layers = []
        cin = widths[0]
        for stage, (width, count) in enumerate(zip(widths, blocks)):
            for k in range(int(count)):
                stride = 2 if (stage > 0 and k == 0) else 1
                layers.append(BasicBlock(cin, width, stride))
                cin = width
        self.layers = nn.Sequential(*layers)
        self.pool = nn.AdaptiveAvgPool2d(1)
        self.fc = nn.Linear(cin, int(outputs))
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
        for m in self.modules():  # zero-init the last BN of each block (a standard trick)
            if isinstance(m, BasicBlock):
                nn.init.zeros_(m.bn2.weight)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc(torch.flatten(self.pool(self.layers(self.stem(x))), 1))
