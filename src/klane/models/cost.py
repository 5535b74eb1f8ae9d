"""Model cost: parameter count, FLOPs per frame (torch.utils.flop_counter: 2 FLOPs per multiply-add), and the
dummy input batch of the right shape that both are measured on (also used to trace exports)."""

from __future__ import annotations

import torch
from torch import nn
from torch.utils.flop_counter import FlopCounterMode

from klane.config.model import model_config
from klane.constants import GRID_ROWS, NUM_PILLARS, PILLAR_FEATURES, POINTS_PER_PILLAR
from klane.models.build import build, build_backbone, build_head, build_model


def count_parameters(model: nn.Module, trainable_only: bool = False) -> int:
    """Number of parameter values (BatchNorm running statistics are buffers and not counted)."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad or not trainable_only)


def dummy_batch(
    model: nn.Module, batch_size: int = 1, device: torch.device | str | None = None, seed: int = 0
) -> dict[str, torch.Tensor]:
    """A random input batch for ``model`` (its ``input_kind`` and ``grid_size``): a projection image in [0, 1), or
    one filled pillar per cell (all 20736 cells for the default 144 grid) with random point features."""
    if device is None:
        device = next(model.parameters()).device
    g = getattr(model, "grid_size", GRID_ROWS)
    gen = torch.Generator().manual_seed(seed)
    if str(device) == "meta":
        if model.input_kind == "proj":
            return {"proj": torch.empty(batch_size, 3, 8 * g, 8 * g, device="meta")}
        p = g * g if g != GRID_ROWS else NUM_PILLARS
        return {
            "pillars": torch.empty(batch_size, p, POINTS_PER_PILLAR, PILLAR_FEATURES, device="meta"),
            "pillar_indices": torch.zeros(batch_size, p, 3, dtype=torch.int32, device="meta"),
        }
    if model.input_kind == "proj":
        return {"proj": torch.rand(batch_size, 3, 8 * g, 8 * g, generator=gen).to(device)}
    p = g * g
    pillars = torch.rand(batch_size, p, POINTS_PER_PILLAR, PILLAR_FEATURES, generator=gen) * 2 - 1
    cells = torch.stack([torch.randperm(p, generator=gen) for _ in range(batch_size)])  # (B, P)
    indices = torch.stack([torch.zeros_like(cells), cells // g, cells % g], dim=-1).to(torch.int32)  # (B, P, 3)
    return {"pillars": pillars.to(device), "pillar_indices": indices.to(device)}


def count_flops(model: nn.Module, batch: dict | None = None) -> int:
    """FLOPs of one forward pass on ``batch`` (default: one dummy frame on the model's device; a model on the
    "meta" device costs nothing to run)."""
    if batch is None:
        batch = dummy_batch(model, 1)
    counter = FlopCounterMode(display=False)
    with torch.no_grad(), counter:
        model(batch)
    return int(counter.get_total_flops())


def model_cost(name: str, **overrides) -> tuple[int, int]:
    """(parameters, FLOPs per frame) of ``build(name, **overrides)``, built on the meta device (fast, no memory)."""
    with torch.device("meta"):
        model = build(name, **overrides)
    model.eval()
    return count_parameters(model), count_flops(model, dummy_batch(model, 1, "meta"))


def _module_cost(module: nn.Module, *inputs) -> tuple[int, int]:
    counter = FlopCounterMode(display=False)
    with torch.no_grad(), counter:
        module(*inputs)
    return count_parameters(module), int(counter.get_total_flops())


def cost_table(model_names: list[str]) -> dict[str, tuple[int, int]]:
    """(parameters, FLOPs per frame) for many default-config networks at once: encoder and backbone + head costs
    add up, so each of the 4 encoders and 15 backbones is built and counted once (on the meta device)."""
    enc_cost: dict = {}
    tail_cost: dict = {}
    table = {}
    for name in model_names:
        cfg = model_config(name)
        enc_name, bb_name = cfg.name.split("-", 1)
        with torch.device("meta"):
            if enc_name not in enc_cost:
                encoder = build_model(cfg).encoder.eval()
                model_like = type(
                    "M", (), {"input_kind": "proj" if enc_name != "pillars" else "pillars", "grid_size": cfg.grid_size}
                )
                batch = dummy_batch(model_like, 1, "meta")
                enc_cost[enc_name] = _module_cost(encoder, *batch.values()), encoder.out_channels
            (enc_params, enc_flops), channels = enc_cost[enc_name]
            if (bb_name, channels) not in tail_cost:
                backbone = build_backbone(cfg.backbone, channels, cfg.grid_size)
                head = build_head(cfg.head, backbone.out_channels, cfg.grid_size)
                tail = nn.Sequential(backbone, head).eval()
                x = torch.empty(1, channels, cfg.grid_size, cfg.grid_size)
                tail_cost[(bb_name, channels)] = _module_cost(tail, x)
        tail_params, tail_flops = tail_cost[(bb_name, channels)]
        table[cfg.name] = (enc_params + tail_params, enc_flops + tail_flops)
    return table
