"""LaneNet: BEV encoder -> backbone -> grid-segmentation head, one forward contract for every LLDN.

``model(batch)`` takes {"proj": (B, 3, 8G, 8G) float} for projector encoders or {"pillars": (B, P, 32, 7) float,
"pillar_indices": (B, P, 3) int} for the pillar encoder (G = grid size, 144) and returns, in train and eval alike,
{"conf": (B, G, G) probability after sigmoid, "cls_logits": (B, 7, G, G) logits, background last}, both in LABEL
orientation (the network works in projection orientation; outputs are flipped in both axes at the end).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

INPUT_KEYS = {"proj": ("proj",), "pillars": ("pillars", "pillar_indices")}


def check_batch(batch: dict, input_kind: str, grid_size: int) -> None:
    """Raise KeyError/ValueError when ``batch`` lacks the inputs of ``input_kind`` or has the wrong shapes."""
    if not isinstance(batch, dict):
        raise TypeError(f"model input must be a dict with keys {INPUT_KEYS[input_kind]}, got {type(batch).__name__}")
    for key in INPUT_KEYS[input_kind]:
        if key not in batch:
            raise KeyError(f"{input_kind} model needs batch[{key!r}]; batch has {sorted(batch)}")
    if input_kind == "proj":
        shape = tuple(batch["proj"].shape)
        side = 8 * grid_size
        if len(shape) != 4 or shape[1:] != (3, side, side):
            raise ValueError(f"batch['proj'] has shape {shape}, expected (B, 3, {side}, {side})")
    else:
        ps, ids = tuple(batch["pillars"].shape), tuple(batch["pillar_indices"].shape)
        if len(ps) != 4 or ps[-1] != 7 or len(ids) != 3 or ids[-1] != 3 or ids[:2] != ps[:2]:
            raise ValueError(
                f"batch['pillars'] {ps} / batch['pillar_indices'] {ids}, expected (B, P, M, 7) / (B, P, 3)"
            )


def to_label_orientation(conf_logit: Tensor, cls_logits: Tensor) -> dict[str, Tensor]:
    """Projection-orientation logits (B, 1, G, G), (B, K, G, G) -> the public output dict in label orientation."""
    conf = torch.sigmoid(conf_logit[:, 0].flip(-2, -1))  # (B, G, G)
    return {"conf": conf, "cls_logits": cls_logits.flip(-2, -1)}


class LaneNet(nn.Module):
    """An LLDN. Attributes: ``encoder``, ``backbone``, ``head``, ``input_kind`` ("proj" | "pillars"), ``name`` and
    ``overrides`` (what ``klane.models.build`` was called with; checkpoints record them), ``config``."""

    def __init__(self, encoder: nn.Module, backbone: nn.Module, head: nn.Module, input_kind: str, grid_size: int = 144):
        super().__init__()
        if input_kind not in INPUT_KEYS:
            raise ValueError(f"unknown input kind {input_kind!r}; choose from {sorted(INPUT_KEYS)}")
        self.encoder = encoder
        self.backbone = backbone
        self.head = head
        self.input_kind = input_kind
        self.grid_size = grid_size
        self.name = "custom"
        self.overrides: dict = {}
        self.config = None

    def encode(self, batch: dict) -> Tensor:
        """Encoder map (B, C, G, G) in projection orientation."""
        check_batch(batch, self.input_kind, self.grid_size)
        if self.input_kind == "proj":
            return self.encoder(batch["proj"])
        return self.encoder(batch["pillars"], batch["pillar_indices"])

    def forward(self, batch: dict) -> dict[str, Tensor]:
        raw = self.head(self.backbone(self.encode(batch)))
        return to_label_orientation(raw["conf_logit"], raw["cls_logits"])

    def fuse(self) -> nn.Module:
        """An inference-only copy with BatchNorm folded into convs and the linear tail folded (see models/fuse.py)."""
        from klane.models.fuse import fuse_model

        return fuse_model(self)
