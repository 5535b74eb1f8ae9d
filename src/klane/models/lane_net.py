"""LaneNet: BEV encoder -> backbone -> grid-segmentation head, one forward contract for every LLDN.

``model(batch)`` takes {"proj": (B, 3, 8G, 8G) float} for projector encoders or {"pillars": (B, P, 32, 7) float,
"pillar_indices": (B, P, 3) int} for the pillar encoder (G = grid size, 144) and returns, in train and eval alike,
{"conf": (B, G, G) probability after sigmoid, "cls_logits": (B, 7, G, G) logits, background last}, both in LABEL
orientation (the network works in projection orientation; outputs are flipped in both axes at the end).

One frame may be given without its batch axis ({"proj": (3, 8G, 8G)}, e.g. ``klane.bev.project(points)``), and numpy
arrays in place of tensors (moved to the network's device and float dtype); the outputs then have B = 1. Anything
else gets a one-line error saying what the network takes.
"""

from __future__ import annotations

from torch import Tensor, nn

from klane.models.contract import INPUT_KEYS, as_batch, to_label_orientation
from klane.models.fuse import fuse_model


class LaneNet(nn.Module):
    """An LLDN. Attributes: ``encoder``, ``backbone``, ``head``, ``input_kind`` ("proj" | "pillars"), ``name`` and
    ``config`` (the ModelConfig ``klane.models.build`` built it from; checkpoints record it)."""

    def __init__(self, encoder: nn.Module, backbone: nn.Module, head: nn.Module, input_kind: str, grid_size: int):
        super().__init__()
        if input_kind not in INPUT_KEYS:
            raise ValueError(f"unknown input kind {input_kind!r}; choose from {sorted(INPUT_KEYS)}")
        self.encoder = encoder
        self.backbone = backbone
        self.head = head
        self.input_kind = input_kind
        self.grid_size = grid_size
        self.name = "custom"
        self.config = None  # set by klane.models.build

    def encode(self, batch: dict) -> Tensor:
        """Encoder map (B, C, G, G) in projection orientation (``batch`` as ``model(batch)`` takes it)."""
        batch = as_batch(batch, self.input_kind, self.grid_size, next(self.parameters(), None))
        if self.input_kind == "proj":
            return self.encoder(batch["proj"])
        return self.encoder(batch["pillars"], batch["pillar_indices"])

    def forward(self, batch: dict) -> dict[str, Tensor]:
        raw = self.head(self.backbone(self.encode(batch)))
        return to_label_orientation(raw["conf_logit"], raw["cls_logits"])

    def fuse(self) -> nn.Module:
        """An inference-only copy with BatchNorm folded into convs and the linear tail folded (see models/fuse.py)."""
        return fuse_model(self)
