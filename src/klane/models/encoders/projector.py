"""Point projector encoder ProjN: ResNet trunk on the projection image cut at 1/8 resolution, 1x1 conv to C."""

from __future__ import annotations

from torch import Tensor, nn

from klane.models.layers.resnet import ResNetTrunk


class ProjectorEncoder(nn.Module):
    """(B, 3, 1152, 1152) projection image -> (B, C, 144, 144), projection orientation.

    Args:
        block: "basic" (Proj14/Proj28) or "bottleneck" (Proj41).
        layers: residual blocks in layer1..3: (2, 2, 2) Proj14, (3, 4, 6) Proj28 and Proj41.
        width: channels of the stem and layer1 (the paper's in ProjectorConfig; smaller for CPU-sized models).
        out_channels: C, channels of the 1x1 output conv (no bias).
    """

    def __init__(self, *, block: str, layers: tuple[int, int, int], width: int, out_channels: int):
        super().__init__()
        self.trunk = ResNetTrunk(block=block, layers=layers, width=width)
        self.out = nn.Conv2d(self.trunk.out_channels, out_channels, 1, bias=False)
        self.out_channels = out_channels

    def forward(self, proj: Tensor) -> Tensor:
        return self.out(self.trunk(proj))  # (B, C, H/8, W/8)
