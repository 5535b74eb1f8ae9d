"""Building blocks shared by several model files: ResNet blocks and trunk, CBAM attention, BN folding."""

from klane.models.layers.cbam import CBAM
from klane.models.layers.resnet import BasicBlock, Bottleneck, ResNetTrunk

__all__ = ["CBAM", "BasicBlock", "Bottleneck", "ResNetTrunk"]
