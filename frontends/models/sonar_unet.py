"""A compact U-Net for pipe segmentation in polar sonar images (after seed 001, Fig. 2).

Seed 001 simplifies U-Net (fewer feature channels, average pooling down, transposed
convolutions up, batch norm + ReLU after every convolution, a dropout layer, one output
convolution without batch norm). To run a 512 x 512 image at >= 10 Hz on one CPU core, this
one also starts with a stride-2 convolution (the sonar's 1 degree beams span four 0.25 degree
columns, so half the width loses no azimuth detail) and ends with a stride-2 transposed
convolution back to full resolution, where one more convolution sees the upsampled features
beside the input image itself: a pipe's echo is only 5-9 range bins deep, so a one-bin error
on each side costs a fifth of its Dice, and the input's own bins place the edges.
"""

from __future__ import annotations

from itertools import pairwise

import torch
from torch import nn


def _block(c_in: int, c_out: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, 3, padding=1, bias=False),
        nn.BatchNorm2d(c_out),
        nn.ReLU(inplace=True),
        nn.Conv2d(c_out, c_out, 3, padding=1, bias=False),
        nn.BatchNorm2d(c_out),
        nn.ReLU(inplace=True),
    )


class SonarUNet(nn.Module):
    """Input (B, 1, H, W) normalised intensity, H and W multiples of 16; output (B, 1, H, W)
    pipe logits."""

    def __init__(self, channels: tuple[int, ...] = (8, 16, 32, 64), dropout: float = 0.2) -> None:
        super().__init__()
        self.channels = tuple(channels)
        self.stem = nn.Sequential(
            nn.Conv2d(1, channels[0], 3, stride=2, padding=1, bias=False),
            nn.BatchNorm2d(channels[0]),
            nn.ReLU(inplace=True),
        )
        self.down = nn.ModuleList(
            [_block(channels[0], channels[0])]
            + [_block(a, b) for a, b in pairwise(channels)]
        )
        self.pool = nn.AvgPool2d(2)
        self.dropout = nn.Dropout2d(dropout)
        self.up = nn.ModuleList(
            [nn.ConvTranspose2d(b, a, 2, stride=2) for a, b in pairwise(channels)]
        )
        self.merge = nn.ModuleList([_block(2 * a, a) for a in channels[:-1]])
        self.upsample = nn.Sequential(
            nn.ConvTranspose2d(channels[0], channels[0], 2, stride=2),
            nn.ReLU(inplace=True),
        )
        self.head = nn.Sequential(
            nn.Conv2d(channels[0] + 1, channels[0], 3, padding=1, bias=False),
            nn.BatchNorm2d(channels[0]),
            nn.ReLU(inplace=True),
            nn.Conv2d(channels[0], 1, 1),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Pipe logits of a batch."""
        image = x
        x = self.stem(x)
        skips = []
        for level, block in enumerate(self.down):
            x = block(x if level == 0 else self.pool(x))
            skips.append(x)
        x = self.dropout(skips.pop())
        for up, merge in zip(reversed(self.up), reversed(self.merge), strict=True):
            x = merge(torch.cat([up(x), skips.pop()], dim=1))
        return self.head(torch.cat([self.upsample(x), image], dim=1))
