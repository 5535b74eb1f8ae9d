"""PointPillars-style encoder: shared linear 7 -> C (no bias), BN, ReLU, max over the points of a pillar, then
scatter of each pillar's C-vector onto a C x H x W canvas at (x_cell, y_cell) -- projection orientation (row =
x_cell, nearest first; col = y_cell, rightmost first). The scatter stays on the input's device.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn


class PillarEncoder(nn.Module):
    """(B, P, M, F) pillars + (B, P, 3) int indices (0, x_cell, y_cell) -> (B, C, grid, grid).

    Empty pillars (all features zero, the padding rows of the K-Lane pillar tensor) are not scattered; cell
    index ``grid`` (a point exactly on the far or left ROI edge) is clipped to ``grid - 1``; cells without a
    pillar stay 0. Duplicate cells (not produced by K-Lane tensors) would add up.
    """

    conv_bn_pairs = (("linear", "bn"),)

    def __init__(self, *, in_features: int, out_channels: int, grid_size: int):
        super().__init__()
        self.linear = nn.Linear(in_features, out_channels, bias=False)
        self.bn = nn.BatchNorm1d(out_channels)
        self.relu = nn.ReLU(inplace=True)
        self.out_channels = out_channels
        self.grid_size = grid_size

    def forward(self, pillars: Tensor, indices: Tensor) -> Tensor:
        b, p, m, _f = pillars.shape
        x = self.linear(pillars)  # (B, P, M, C)
        x = self.bn(x.reshape(b * p * m, -1)).reshape(b, p, m, -1)  # BN over every point slot
        x = self.relu(x).amax(dim=2)  # (B, P, C)
        filled = pillars.flatten(2).abs().amax(dim=2) > 0  # (B, P) True where the pillar holds points
        x = x * filled.unsqueeze(-1).to(x.dtype)
        g = self.grid_size
        rows = indices[..., 1].long().clamp(0, g - 1)  # (B, P) x_cell
        cols = indices[..., 2].long().clamp(0, g - 1)  # (B, P) y_cell
        batch = torch.arange(b, device=pillars.device).unsqueeze(1).expand(b, p)  # (B, P)
        flat = (batch * g + rows) * g + cols  # (B, P) index into the B*g*g cells
        canvas = x.new_zeros(b * g * g, x.shape[-1])  # (B*g*g, C)
        canvas = canvas.index_put((flat.reshape(-1),), x.reshape(b * p, -1), accumulate=True)
        return canvas.reshape(b, g, g, -1).permute(0, 3, 1, 2)  # (B, C, g, g)
