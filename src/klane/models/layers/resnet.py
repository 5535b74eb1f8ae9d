"""ResNet blocks and a ResNet trunk (stem + layer1..3, no layer4), written here because torchvision is not a
dependency. Names of submodules (conv1, bn1, layer1.0.conv1, downsample.0/1, ...) follow torchvision's layout, so
the published checkpoint maps onto them one to one.

Dilation follows torchvision's ``replace_stride_with_dilation``: in a dilated layer the first block keeps the
previous dilation (1) with stride 1, every later block uses the new dilation (2).
"""

from __future__ import annotations

from torch import Tensor, nn


def conv3x3(c_in: int, c_out: int, stride: int = 1, dilation: int = 1) -> nn.Conv2d:
    return nn.Conv2d(c_in, c_out, 3, stride=stride, padding=dilation, dilation=dilation, bias=False)


def conv1x1(c_in: int, c_out: int, stride: int = 1) -> nn.Conv2d:
    return nn.Conv2d(c_in, c_out, 1, stride=stride, bias=False)


class BasicBlock(nn.Module):
    """Two 3x3 conv + BN, identity (or 1x1 conv + BN) skip; ResNet-18/34 block."""

    expansion = 1
    conv_bn_pairs = (("conv1", "bn1"), ("conv2", "bn2"))

    def __init__(self, c_in: int, planes: int, stride: int = 1, dilation: int = 1, downsample: nn.Module | None = None):
        super().__init__()
        self.conv1 = conv3x3(c_in, planes, stride, dilation)
        self.bn1 = nn.BatchNorm2d(planes)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = conv3x3(planes, planes, 1, dilation)
        self.bn2 = nn.BatchNorm2d(planes)
        self.downsample = downsample

    def forward(self, x: Tensor) -> Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


class Bottleneck(nn.Module):
    """1x1 -> 3x3 (stride, dilation) -> 1x1 (x4) bottleneck; ResNet-50 block (stride on the 3x3, torchvision v1.5)."""

    expansion = 4
    conv_bn_pairs = (("conv1", "bn1"), ("conv2", "bn2"), ("conv3", "bn3"))

    def __init__(self, c_in: int, planes: int, stride: int = 1, dilation: int = 1, downsample: nn.Module | None = None):
        super().__init__()
        self.conv1 = conv1x1(c_in, planes)
        self.bn1 = nn.BatchNorm2d(planes)
        self.conv2 = conv3x3(planes, planes, stride, dilation)
        self.bn2 = nn.BatchNorm2d(planes)
        self.conv3 = conv1x1(planes, planes * 4)
        self.bn3 = nn.BatchNorm2d(planes * 4)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = downsample

    def forward(self, x: Tensor) -> Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.relu(self.bn2(self.conv2(out)))
        out = self.bn3(self.conv3(out))
        return self.relu(out + identity)


BLOCKS = {"basic": BasicBlock, "bottleneck": Bottleneck}


class ResNetTrunk(nn.Module):
    """ResNet stem + layer1 (w), layer2 (2w, stride 2), layer3 (4w, stride replaced by dilation 2).

    Input (B, 3, H, W); output (B, 4w * expansion, H/8, W/8).
    """

    def __init__(self, *, block: str, layers: tuple[int, int, int], width: int):
        super().__init__()
        if block not in BLOCKS:
            raise ValueError(f"unknown ResNet block {block!r}; choose from {sorted(BLOCKS)}")
        if len(layers) != 3 or min(layers) < 1:
            raise ValueError(f"ResNet trunk needs 3 positive block counts, got {tuple(layers)}")
        cls = BLOCKS[block]
        self._block = cls
        self._c = width
        self._dilation = 1
        self.conv1 = nn.Conv2d(3, width, 7, stride=2, padding=3, bias=False)
        self.bn1 = nn.BatchNorm2d(width)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, stride=2, padding=1)
        self.layer1 = self._make_layer(width, layers[0], stride=1)
        self.layer2 = self._make_layer(2 * width, layers[1], stride=2)
        self.layer3 = self._make_layer(4 * width, layers[2], stride=2, dilate=True)
        self.out_channels = 4 * width * cls.expansion
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")

    conv_bn_pairs = (("conv1", "bn1"),)

    def _make_layer(self, planes: int, blocks: int, stride: int, dilate: bool = False) -> nn.Sequential:
        cls = self._block
        previous_dilation = self._dilation
        if dilate:
            self._dilation *= stride
            stride = 1
        downsample = None
        if stride != 1 or self._c != planes * cls.expansion:
            downsample = nn.Sequential(
                conv1x1(self._c, planes * cls.expansion, stride), nn.BatchNorm2d(planes * cls.expansion)
            )
        layers = [cls(self._c, planes, stride, previous_dilation, downsample)]
        self._c = planes * cls.expansion
        layers += [cls(self._c, planes, 1, self._dilation) for _ in range(1, blocks)]
        return nn.Sequential(*layers)

    def forward(self, x: Tensor) -> Tensor:
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))  # (B, w, H/4, W/4)
        x = self.layer1(x)
        x = self.layer2(x)  # (B, 2w*e, H/8, W/8)
        return self.layer3(x)  # (B, 4w*e, H/8, W/8)
