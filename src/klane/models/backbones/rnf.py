"""RNF: the paper's CNN counterparts (ResNet + FPN) on the encoder map.

Five stages, widths (64, 64, 128, 256, 256). Each stage: one 3x3 conv + BN + ReLU (stride 2 in stages 2-5 for
RNF-S/C; stride 1 and dilation 2 for RNF-D), then residual blocks (two 3x3 conv + BN, identity skip; with CBAM
for RNF-C). Every stage output is brought back to the input resolution by a transposed conv (k = s = its
downsampling factor; a 1x1 conv where there is none) and the five are concatenated (the FPN), giving
sum(widths) = 768 channels for the head.

Depth = 3x3 conv layers of the stages: 5 stage convs + 2 per residual block. The spec's depths map to residual
blocks per stage as RNF_BLOCKS below: 23 = (1, 2, 2, 2, 2) as the published architecture describes, 13 = (1, 1, 1, 1, 0);
8 (odd, so not reachable as 5 + 2k) is taken as (1, 0, 0, 0, 0), i.e. 7 stage convs + the FPN.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from klane.config.model import RNF_BLOCKS  # noqa: F401  (the table lives with the torch-free configs)
from klane.models.layers.cbam import CBAM

RNF_KINDS = ("s", "d", "c")


class ResBlock(nn.Module):
    """Two 3x3 conv + BN with an identity skip (optionally CBAM on the residual branch)."""

    conv_bn_pairs = (("conv1", "bn1"), ("conv2", "bn2"))

    def __init__(self, channels: int, dilation: int = 1, cbam: bool = False):
        super().__init__()
        pad = dilation
        self.conv1 = nn.Conv2d(channels, channels, 3, padding=pad, dilation=dilation, bias=False)
        self.bn1 = nn.BatchNorm2d(channels)
        self.conv2 = nn.Conv2d(channels, channels, 3, padding=pad, dilation=dilation, bias=False)
        self.bn2 = nn.BatchNorm2d(channels)
        self.relu = nn.ReLU(inplace=True)
        self.cbam = CBAM(channels) if cbam else nn.Identity()

    def forward(self, x: Tensor) -> Tensor:
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.cbam(self.bn2(self.conv2(out)))
        return self.relu(out + x)


class Stage(nn.Module):
    """3x3 conv (stride or dilation) + BN + ReLU, then ``blocks`` residual blocks."""

    conv_bn_pairs = (("conv", "bn"),)

    def __init__(self, c_in: int, c_out: int, stride: int, dilation: int, blocks: int, cbam: bool):
        super().__init__()
        self.conv = nn.Conv2d(c_in, c_out, 3, stride=stride, padding=dilation, dilation=dilation, bias=False)
        self.bn = nn.BatchNorm2d(c_out)
        self.relu = nn.ReLU(inplace=True)
        self.blocks = nn.Sequential(*(ResBlock(c_out, dilation, cbam) for _ in range(blocks)))

    def forward(self, x: Tensor) -> Tensor:
        return self.blocks(self.relu(self.bn(self.conv(x))))


class RNF(nn.Module):
    """(B, C, H, W) -> (B, sum(widths), H, W). ``kind``: "s" strided, "d" dilated, "c" strided + CBAM."""

    def __init__(self, *, in_channels: int, kind: str, blocks: tuple[int, ...], widths: tuple[int, ...]):
        super().__init__()
        if kind not in RNF_KINDS:
            raise ValueError(f"unknown RNF kind {kind!r}; choose from {list(RNF_KINDS)}")
        if len(blocks) != len(widths):
            raise ValueError(f"RNF needs one block count per stage: {len(widths)} widths, {len(blocks)} counts")
        self.stages = nn.ModuleList()
        self.ups = nn.ModuleList()
        c, scale = in_channels, 1
        for i, (w, n) in enumerate(zip(widths, blocks)):
            stride = 1 if i == 0 or kind == "d" else 2
            dilation = 2 if kind == "d" and i > 0 else 1
            scale *= stride
            self.stages.append(Stage(c, w, stride, dilation, n, cbam=kind == "c"))
            up = nn.Conv2d(w, w, 1) if scale == 1 else nn.ConvTranspose2d(w, w, scale, stride=scale)
            self.ups.append(up)
            c = w
        self.out_channels = sum(widths)
        self.downsampling = scale

    def forward(self, x: Tensor) -> Tensor:
        if x.shape[-1] % self.downsampling or x.shape[-2] % self.downsampling:
            raise ValueError(f"RNF input side must be a multiple of {self.downsampling}, got {tuple(x.shape[-2:])}")
        outs = []
        for stage, up in zip(self.stages, self.ups):
            x = stage(x)
            outs.append(up(x))  # (B, w_i, H, W)
        return torch.cat(outs, dim=1)  # (B, sum(widths), H, W)
