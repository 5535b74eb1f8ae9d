"""Backbones. Contract: (B, C, H, W) encoder map (projection orientation) -> (B, C_out, H, W) head input.

- ``GFCTransformer`` (GFC-T) and ``GFCMixer`` (GFC-M): global feature correlators on 8x8 patches. Hooks for
  klane.explain.capture: ``.blocks`` (token blocks) and ``.tokens_to_map(tokens)``; GFC-T blocks have ``attn.attend``.
- ``RNF``: ResNet + FPN CNN counterparts (strided, dilated, CBAM). Hook: ``.stages``.
"""

from klane.models.backbones.gfc import GFCMixer, GFCTransformer
from klane.models.backbones.rnf import RNF

__all__ = ["RNF", "GFCMixer", "GFCTransformer"]
