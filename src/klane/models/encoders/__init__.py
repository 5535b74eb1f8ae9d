"""BEV encoders. Contract: inputs -> (B, C, H, W) feature map in PROJECTION orientation (H = W = 144 by default).

- ``ProjectorEncoder``: (B, 3, 8H, 8W) projection image -> ResNet trunk -> 1x1 conv to C.
- ``PillarEncoder``: (B, P, M, 7) pillars + (B, P, 3) indices -> PointNet (linear, BN, ReLU, max) -> scatter.
"""

from klane.models.encoders.pillars import PillarEncoder
from klane.models.encoders.projector import ProjectorEncoder

__all__ = ["PillarEncoder", "ProjectorEncoder"]
