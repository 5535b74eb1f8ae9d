"""Loss of the grid-segmentation head (models.md): soft dice on the confidence over the whole batch plus
cross-entropy over the 7 classes at every cell (background = class 6)."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from klane.constants import BACKGROUND, NUM_CLASSES, NUM_LANES


def targets_from_label(label: Tensor, grid_cols: int = 144) -> tuple[Tensor, Tensor]:
    """(B, G, G + 6) uint8 label (label orientation; 0..5 lane ids, 255 background) ->
    (conf target (B, G, G) float 0/1, class target (B, G, G) int64 with background = 6)."""
    if label.dim() != 3 or label.shape[-1] < grid_cols:
        raise ValueError(f"label has shape {tuple(label.shape)}, expected (B, {grid_cols}, {grid_cols + NUM_LANES})")
    grid = label[..., :grid_cols].long()  # (B, G, G)
    bad = (grid != BACKGROUND) & ((grid < 0) | (grid >= NUM_LANES))
    if bool(bad.any()):
        raise ValueError(
            f"label holds values outside 0..{NUM_LANES - 1} and {BACKGROUND}: {grid[bad].unique().tolist()}"
        )
    background = grid == BACKGROUND
    cls_target = torch.where(background, torch.full_like(grid, NUM_CLASSES - 1), grid)
    return (~background).to(torch.float32), cls_target


def soft_dice(prob: Tensor, target: Tensor, eps: float = 1e-6) -> Tensor:
    """1 - 2 sum(p y) / (sum(p^2) + sum(y^2) + eps), summed over the whole batch."""
    return 1.0 - 2.0 * (prob * target).sum() / ((prob * prob).sum() + (target * target).sum() + eps)


def lane_loss(out: dict[str, Tensor], label: Tensor) -> tuple[Tensor, dict[str, Tensor]]:
    """Total loss = dice(conf) + CE(cls_logits).

    Args:
        out: model output, "conf" (B, G, G) probability and "cls_logits" (B, 7, G, G), label orientation.
        label: (B, G, G + 6) uint8 K-Lane labels (the first G columns are the grid).

    Returns:
        (total, {"dice": dice, "ce": ce}) scalar tensors.
    """
    conf, logits = out["conf"], out["cls_logits"]
    conf_t, cls_t = targets_from_label(label.to(conf.device), conf.shape[-1])
    if conf_t.shape != conf.shape:
        raise ValueError(f"label grid {tuple(conf_t.shape)} does not match the output {tuple(conf.shape)}")
    dice = soft_dice(conf.float(), conf_t)
    ce = F.cross_entropy(logits.float(), cls_t)
    return dice + ce, {"dice": dice.detach(), "ce": ce.detach()}
