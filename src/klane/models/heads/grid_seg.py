"""Grid-segmentation head: two branches of two 1x1 convs each (with biases, NO activation in between, as in the
published implementation): confidence C -> 2C -> 1, classification C -> 2C -> 7 (6 lanes + background last)."""

from __future__ import annotations

from torch import Tensor, nn


class GridSegHead(nn.Module):
    """(B, C, H, W) -> {"conf_logit": (B, 1, H, W), "cls_logits": (B, num_classes, H, W)} raw logits."""

    def __init__(self, *, in_channels: int, hidden: int | None, num_classes: int):
        super().__init__()
        hidden = hidden or 2 * in_channels
        self.conf = nn.Sequential(nn.Conv2d(in_channels, hidden, 1), nn.Conv2d(hidden, 1, 1))
        self.cls = nn.Sequential(nn.Conv2d(in_channels, hidden, 1), nn.Conv2d(hidden, num_classes, 1))

    def forward(self, x: Tensor) -> dict[str, Tensor]:
        return {"conf_logit": self.conf(x), "cls_logits": self.cls(x)}
