"""Detection heads. Contract: (B, C, H, W) -> dict of raw logits in projection orientation."""

from klane.models.heads.grid_seg import GridSegHead

__all__ = ["GridSegHead"]
