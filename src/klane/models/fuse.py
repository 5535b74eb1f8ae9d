"""Faster inference with the same outputs.

``fuse_model(model)`` returns an inference-only copy where
1. every BatchNorm is folded into the conv/linear before it (``conv_bn_pairs`` of the blocks, and
   Conv -> BN pairs inside nn.Sequential);
2. the linear tail is folded: for GFC backbones, the unflatten of each N_h-token into a p x p x c patch, the 1x1
   conv c -> C_out and both head branches (C_out -> 2C_out -> 1 and -> 7, no activations) are one affine map per
   cell, c -> 8, i.e. one Linear N_h -> p*p*8 per token (block diagonal); for RNF the two head branches become
   one 1x1 conv C -> 8. Folding is computed in float64.

``prepare_for_inference(model, device, precision)`` adds channels-last and (``precision`` "bf16" / "fp16")
autocast on CUDA; on CPU it only moves the model and sets eval mode.
"""

from __future__ import annotations

import copy
import itertools

import torch
from torch import Tensor, nn

from klane.constants import GRID_ROWS
from klane.models.backbones.gfc import _GFC, unpatchify
from klane.models.contract import as_batch, to_label_orientation
from klane.models.runtime import autocast, check_precision, to_channels_last


def _fold_pair(layer: nn.Module, bn: nn.Module) -> None:
    """Fold ``bn`` (eval statistics) into ``layer`` (Conv2d or Linear; output channels first) in place."""
    w = layer.weight.detach().double()
    b = (
        layer.bias.detach().double()
        if layer.bias is not None
        else torch.zeros(w.shape[0], dtype=torch.float64, device=w.device)
    )
    scale = bn.weight.detach().double() / torch.sqrt(bn.running_var.double() + bn.eps)
    w = w * scale.reshape(-1, *([1] * (w.dim() - 1)))
    b = (b - bn.running_mean.double()) * scale + bn.bias.detach().double()
    layer.weight = nn.Parameter(w.to(layer.weight.dtype))
    layer.bias = nn.Parameter(b.to(layer.weight.dtype))


def fold_batchnorm(model: nn.Module) -> nn.Module:
    """Fold every BatchNorm that directly follows a conv/linear into it (in place); the BN becomes Identity."""
    for module in list(model.modules()):
        for conv_name, bn_name in getattr(module, "conv_bn_pairs", ()):
            bn = getattr(module, bn_name)
            if isinstance(bn, nn.Identity):
                continue
            _fold_pair(getattr(module, conv_name), bn)
            setattr(module, bn_name, nn.Identity())
        if isinstance(module, nn.Sequential):
            children = list(module._modules.items())
            for (_, a), (bn_key, b) in itertools.pairwise(children):
                if isinstance(a, (nn.Conv2d, nn.Linear)) and isinstance(b, nn.modules.batchnorm._BatchNorm):
                    _fold_pair(a, b)
                    module._modules[bn_key] = nn.Identity()
    return model


def head_affine(head: nn.Module) -> tuple[Tensor, Tensor]:
    """The grid-seg head as one affine map per cell: (A (1 + K, C), a (1 + K,)) float64, conf row first."""
    mats, biases = [], []
    for branch in (head.conf, head.cls):
        w1 = branch[0].weight.detach().double().flatten(1)  # (H, C)
        w2 = branch[1].weight.detach().double().flatten(1)  # (K, H)
        mats.append(w2 @ w1)
        biases.append(w2 @ branch[0].bias.detach().double() + branch[1].bias.detach().double())
    return torch.cat(mats), torch.cat(biases)


class FusedGFCTail(nn.Module):
    """GFC token blocks, then one Linear N_h -> p*p*(1+K) per token (the folded unflatten + 1x1 conv + head)."""

    def __init__(self, gfc: _GFC, head: nn.Module):
        super().__init__()
        self.gfc = gfc
        a, bias = head_affine(head)  # (8, C_out), (8,)
        w0 = gfc.out_conv.weight.detach().double().flatten(1)  # (C_out, c)
        cell_w = a @ w0  # (8, c)
        cell_b = a @ gfc.out_conv.bias.detach().double() + bias  # (8,)
        pp = gfc.patch_size**2
        dtype, device = gfc.out_conv.weight.dtype, gfc.out_conv.weight.device
        self.cell = nn.Linear(gfc.hidden_dim, pp * cell_w.shape[0], device=device, dtype=dtype)
        with torch.no_grad():
            self.cell.weight.copy_(torch.kron(torch.eye(pp, dtype=torch.float64, device=device), cell_w).to(dtype))
            self.cell.bias.copy_(cell_b.repeat(pp).to(dtype))
        del self.gfc.out_conv

    def forward(self, x: Tensor) -> tuple[Tensor, Tensor]:
        out = self.cell(self.gfc.forward_tokens(x))  # (B, L, p*p*8)
        maps = unpatchify(out, self.gfc.patch_size, self.gfc.grid, self.gfc.grid)  # (B, 8, H, W)
        return maps[:, :1], maps[:, 1:]


class FusedConvTail(nn.Module):
    """A CNN backbone, then one 1x1 conv C -> 1+K (the folded head)."""

    def __init__(self, backbone: nn.Module, head: nn.Module):
        super().__init__()
        self.backbone = backbone
        a, bias = head_affine(head)
        dtype, device = head.conf[0].weight.dtype, head.conf[0].weight.device
        self.cell = nn.Conv2d(a.shape[1], a.shape[0], 1, device=device, dtype=dtype)
        with torch.no_grad():
            self.cell.weight.copy_(a.reshape(*a.shape, 1, 1).to(dtype))
            self.cell.bias.copy_(bias.to(dtype))

    def forward(self, x: Tensor) -> tuple[Tensor, Tensor]:
        maps = self.cell(self.backbone(x))  # (B, 8, H, W)
        return maps[:, :1], maps[:, 1:]


class FusedLaneNet(nn.Module):
    """Inference-only LaneNet with the same forward contract (input dict -> conf, cls_logits, label orientation)."""

    def __init__(self, encoder: nn.Module, tail: nn.Module, input_kind: str, grid_size: int, name: str = "custom"):
        super().__init__()
        self.encoder = encoder
        self.tail = tail
        self.input_kind = input_kind
        self.grid_size = grid_size
        self.name = name

    def forward(self, batch: dict) -> dict[str, Tensor]:
        batch = as_batch(batch, self.input_kind, self.grid_size, next(self.parameters(), None))
        if self.input_kind == "proj":
            features = self.encoder(batch["proj"])
        else:
            features = self.encoder(batch["pillars"], batch["pillar_indices"])
        conf_logit, cls_logits = self.tail(features)
        return to_label_orientation(conf_logit, cls_logits)


def fuse_model(model: nn.Module) -> FusedLaneNet:
    """An inference-only, BN-folded, tail-folded copy of a LaneNet (``model`` itself is not changed)."""
    model = copy.deepcopy(model).eval()
    fold_batchnorm(model)
    if isinstance(model.backbone, _GFC):
        tail = FusedGFCTail(model.backbone, model.head)
    else:
        tail = FusedConvTail(model.backbone, model.head)
    fused = FusedLaneNet(model.encoder, tail, model.input_kind, model.grid_size, getattr(model, "name", "custom"))
    for p in fused.parameters():
        p.requires_grad_(False)
    return fused.eval()


class _AutocastWrapper(nn.Module):
    """Runs the wrapped model under CUDA autocast of ``precision`` with channels-last inputs; float32 outputs."""

    def __init__(self, model: nn.Module, precision: str, channels_last: bool):
        super().__init__()
        self.model = model
        self.precision = precision
        self.channels_last = channels_last
        self.input_kind = model.input_kind
        self.grid_size = getattr(model, "grid_size", GRID_ROWS)
        self.name = getattr(model, "name", "custom")

    def forward(self, batch: dict) -> dict[str, Tensor]:
        if self.channels_last:
            batch = to_channels_last(batch)
        with autocast("cuda", self.precision):
            out = self.model(batch)
        return {k: v.float() for k, v in out.items()}


def prepare_for_inference(
    model: nn.Module,
    device: torch.device | str | None = None,
    amp: bool = True,
    channels_last: bool = True,
    precision: str | None = None,
) -> nn.Module:
    """Eval mode on ``device`` (default: CUDA when available, else CPU); on CUDA also channels-last weights and the
    autocast of ``precision`` ("fp32", "bf16", "fp16"; default "bf16" when ``amp`` else "fp32"; outputs come back as
    float32). On CPU it returns the model itself, moved and in eval mode.

    klane's own predictors do not use the autocast wrapper: they run ``klane.models.runtime.forward``, which takes
    the precision (fp32 by default, the published evaluation's numbers)."""
    precision = check_precision(precision or ("bf16" if amp else "fp32"))
    device = torch.device(device if device is not None else ("cuda" if torch.cuda.is_available() else "cpu"))
    model = model.to(device).eval()
    if device.type != "cuda":
        return model
    if channels_last:
        model = model.to(memory_format=torch.channels_last)
    if precision == "fp32":
        return model
    return _AutocastWrapper(model, precision, channels_last)
