"""Looking inside a lane network: block feature maps and GFC-T attention, captured with forward hooks only.

``capture(model, batch, query)`` runs the model once with forward hooks on the backbone's blocks (GFC) or stages
(RNF), on every GFC-T block's ``attn.attend`` softmax and, for a RowRef network, on the lane-correlation blocks'
``head.correlator.blocks[j].attn.attend`` and the head itself (which lanes exist; docs/interfaces.md, "Hooks the
explain tools rely on").
The hooks only copy tensors, so the model's outputs are exactly those of a plain forward. Everything returned is
in label orientation (row 0 farthest ahead, col 0 leftmost), like the network outputs. Pictures of it are
klane.explain.pictures's; running it on a frame of a tree is klane.explain.frame's.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
import torch.nn.functional as F

from klane import constants as C


@dataclass
class Explanation:
    """What ``capture`` saw, first item of the batch, label orientation.

    Attributes:
        conf: (G, G) float32 confidence (probability) of the forward pass.
        cls_logits: (7, G, G) float32 class logits.
        block_names: one name per captured block ("block 1", ...) or RNF stage ("stage 1", ...).
        features: per block, (C_i, G, G) float32 feature maps (GFC tokens unflattened by the network's own
            ``tokens_to_map``; RNF stages upsampled bilinearly to G x G).
        attention: per GFC-T block, (heads, L, L) float32 softmax probabilities (rows sum to one); tokens in the
            network's order (row-major over the patch grid in projection orientation). Empty for other backbones.
        query: the query cell (row, col) in label cells, or None.
        query_token: index of the query's patch among the L tokens, or None.
        query_maps: per GFC-T block, (G, G) float32 head-averaged attention of the query patch over all patches,
            each patch's value spread over its p x p cells (label orientation). Empty without attention or query.
        patch_size: GFC patch side in cells (None for RNF).
        lane_attention: RowRef networks: per lane-correlation block, (heads, K, K) float32 attention of lane token
            i (row) on lane token j (column), lanes in id order; a lane that does not exist is no token (its row
            and column are 0). Empty for other heads.
        lane_exists: RowRef networks: (K,) bool, the lanes stage 1 found (the ones the block refines), else None.
    """

    conf: np.ndarray
    cls_logits: np.ndarray
    block_names: list[str] = field(default_factory=list)
    features: list[np.ndarray] = field(default_factory=list)
    attention: list[np.ndarray] = field(default_factory=list)
    query: tuple[int, int] | None = None
    query_token: int | None = None
    query_maps: list[np.ndarray] = field(default_factory=list)
    patch_size: int | None = None
    lane_attention: list[np.ndarray] = field(default_factory=list)
    lane_exists: np.ndarray | None = None


def query_token(query: tuple[int, int], grid_size: int, patch_size: int) -> int:
    """Token index of the patch holding label cell ``query`` = (row, col): the network sees the flipped map."""
    row, col = query
    if not (0 <= row < grid_size and 0 <= col < grid_size):
        raise ValueError(f"query cell ({row}, {col}) is outside the {grid_size} x {grid_size} label grid")
    prow, pcol = grid_size - 1 - row, grid_size - 1 - col  # projection orientation
    return (prow // patch_size) * (grid_size // patch_size) + pcol // patch_size


def attention_to_map(row: np.ndarray, grid_size: int, patch_size: int) -> np.ndarray:
    """(L,) attention over tokens -> (G, G) label-orientation map, each patch's value on its p x p cells."""
    n = grid_size // patch_size
    patches = np.asarray(row, dtype=np.float32).reshape(n, n)[::-1, ::-1]  # projection -> label orientation
    return np.kron(patches, np.ones((patch_size, patch_size), dtype=np.float32))  # (G, G)


def _frame_lane_attention(attn: torch.Tensor, exists: np.ndarray) -> np.ndarray:
    """The first frame's (heads, K, K) lane attention from the head's (B, heads, K, K) attention. Rows and columns
    of lanes that do not exist are 0 (their tokens are masked out and never written back)."""
    both = exists[:, None] & exists[None, :]  # (K, K)
    return np.where(both, attn[0].float().cpu().numpy(), np.float32(0)).astype(np.float32)


def capture(model, batch: dict, query: tuple[int, int] | None = None) -> Explanation:
    """Run ``model(batch)`` once, recording block outputs and GFC-T attention through forward hooks.

    Args:
        model: a klane LaneNet (any backbone; GFC ones expose ``blocks``/``tokens_to_map``, RNF ``stages``).
        batch: the model's input dict of tensors (see klane.models.LaneNet); only the first item is kept.
        query: label cell (row, col) whose patch's attention is summarised in ``query_maps`` (GFC-T).

    Returns:
        Explanation (numpy, first batch item). The forward is run under torch.no_grad(); the caller picks
        train or eval mode.
    """
    backbone = model.backbone
    grid_size = int(getattr(model, "grid_size", C.GRID_ROWS))
    blocks = getattr(backbone, "blocks", None)
    stages = getattr(backbone, "stages", None)
    correlator = getattr(getattr(model, "head", None), "correlator", None)  # RowRef: the lane-correlation blocks
    raw: dict[str, list] = {"blocks": [], "attn": [], "lane_attn": [], "exists": []}
    handles = []

    def keep(store: str, key: str | None = None):
        def hook(_module, _inputs, output):
            value = output if key is None else output[key]
            raw[store].append(value[:1].detach().clone())  # a copy; returning None leaves the output untouched

        return hook

    try:
        if blocks is not None and hasattr(backbone, "tokens_to_map"):
            handles += [b.register_forward_hook(keep("blocks")) for b in blocks]
            handles += [b.attn.attend.register_forward_hook(keep("attn")) for b in blocks if hasattr(b, "attn")]
            names = [f"block {i + 1}" for i in range(len(blocks))]
        elif stages is not None:
            handles += [s.register_forward_hook(keep("blocks")) for s in stages]
            names = [f"stage {i + 1}" for i in range(len(stages))]
        else:
            handles.append(backbone.register_forward_hook(keep("blocks")))
            names = ["backbone"]
        if correlator is not None:
            handles += [b.attn.attend.register_forward_hook(keep("lane_attn")) for b in correlator.blocks]
            handles.append(model.head.register_forward_hook(keep("exists", "exists")))
        with torch.no_grad():
            out = model(batch)
    finally:
        for h in handles:
            h.remove()

    features = []
    with torch.no_grad():
        for t in raw["blocks"]:
            if t.dim() == 3:  # GFC tokens (1, L, N_h) -> the network's own unflatten
                t = backbone.tokens_to_map(t)
            if t.shape[-2:] != (grid_size, grid_size):
                t = F.interpolate(t, size=(grid_size, grid_size), mode="bilinear", align_corners=False)
            features.append(t[0].flip(-2, -1).float().cpu().numpy())  # (C, G, G) label orientation
    attention = [a[0].float().cpu().numpy() for a in raw["attn"]]  # (heads, L, L)
    exp = Explanation(
        conf=out["conf"][0].float().cpu().numpy(),
        cls_logits=out["cls_logits"][0].float().cpu().numpy(),
        block_names=names,
        features=features,
        attention=attention,
        patch_size=getattr(backbone, "patch_size", None),
    )
    if raw["exists"]:
        exp.lane_exists = raw["exists"][0][0].cpu().numpy()
        exp.lane_attention = [_frame_lane_attention(a, exp.lane_exists) for a in raw["lane_attn"]]
    if query is not None and attention and exp.patch_size:
        exp.query = (int(query[0]), int(query[1]))
        exp.query_token = query_token(exp.query, grid_size, exp.patch_size)
        exp.query_maps = [attention_to_map(a[:, exp.query_token].mean(0), grid_size, exp.patch_size) for a in attention]
    return exp
