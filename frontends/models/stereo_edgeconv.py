"""A compact EdgeConv network (after DGCNN, seed 000's segmentation network) for per-point
pipe / valve / background labels of a stereo cloud.

Three EdgeConv layers, their outputs concatenated, a point-wise layer, a global max-pooled
feature appended to every point, and a point-wise classifier with dropout (DGCNN's
segmentation head). Each EdgeConv layer is ``LeakyReLU(BN(max_j theta (x_j - x_i) + phi x_i))``
over a point's neighbours ``j``: EdgeConv with a linear edge function, its normalisation and
activation after the max. Differences from DGCNN, for one CPU core: that order (the max of a
linear edge function is ``max_j theta x_j + (phi - theta) x_i``, a gather and a max over per
point products, with nothing evaluated per edge), and a neighbour graph built once on the
points (k nearest in space; the third layer uses a dilated graph of every other of the 2k
nearest for a wider reach) instead of recomputed in feature space per layer.

Tensors are channels-last: features (B, N, C), neighbour indices (B, N, k).
"""

from __future__ import annotations

import torch
from torch import nn


class _PointNorm(nn.Module):
    """Batch norm of channels-last point features (B, N, C), then LeakyReLU."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.norm = nn.BatchNorm1d(channels)
        self.act = nn.LeakyReLU(0.2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, n, c = x.shape
        return self.act(self.norm(x.reshape(b * n, c)).view(b, n, c))


class EdgeConv(nn.Module):
    """``LeakyReLU(BN(max_j theta (x_j - x_i) + phi x_i))`` over the neighbours ``idx``."""

    def __init__(self, c_in: int, c_out: int) -> None:
        super().__init__()
        self.theta = nn.Linear(c_in, c_out, bias=False)
        self.phi = nn.Linear(c_in, c_out, bias=False)
        self.out = _PointNorm(c_out)

    def forward(self, x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
        """x (B, N, C), idx (B, N, k) -> (B, N, C_out)."""
        b, n, _ = x.shape
        neighbour = self.theta(x)
        # Gathered neighbour-major (B, k, N, C): index_select and a max over whole slabs are
        # several times faster on a CPU than fancy indexing and a max over the inner axis.
        offset = (torch.arange(b, device=x.device) * n).view(b, 1, 1)
        flat = (idx.transpose(1, 2) + offset).reshape(-1)
        gathered = torch.index_select(neighbour.reshape(b * n, -1), 0, flat)
        pooled = gathered.view(b, idx.shape[-1], n, -1).amax(dim=1)
        return self.out(pooled + self.phi(x) - neighbour)


class StereoEdgeConvNet(nn.Module):
    """Per-point class logits (B, N, classes) from point features (B, N, C) and two neighbour
    graphs (B, N, k): the near one and the dilated one."""

    def __init__(self, in_channels: int, width: int = 64, classes: int = 3) -> None:
        super().__init__()
        self.edge1 = EdgeConv(in_channels, width)
        self.edge2 = EdgeConv(width, width)
        self.edge3 = EdgeConv(width, width)
        self.local = nn.Linear(3 * width, 2 * width, bias=False)
        self.local_norm = _PointNorm(2 * width)
        self.hidden1 = nn.Linear(5 * width, 2 * width, bias=False)
        self.norm1 = _PointNorm(2 * width)
        self.dropout = nn.Dropout(0.3)
        self.hidden2 = nn.Linear(2 * width, width, bias=False)
        self.norm2 = _PointNorm(width)
        self.classify = nn.Linear(width, classes)

    def forward(self, x: torch.Tensor, near: torch.Tensor, wide: torch.Tensor) -> torch.Tensor:
        """Logits (B, N, classes)."""
        x1 = self.edge1(x, near)
        x2 = self.edge2(x1, near)
        x3 = self.edge3(x2, wide)
        local = torch.cat([x1, x2, x3], dim=2)
        pooled = self.local_norm(self.local(local)).amax(dim=1, keepdim=True)
        hidden = torch.cat([local, pooled.expand(-1, local.shape[1], -1)], dim=2)
        hidden = self.dropout(self.norm1(self.hidden1(hidden)))
        return self.classify(self.norm2(self.hidden2(hidden)))
