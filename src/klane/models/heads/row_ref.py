"""Row-wise lane correlation head (docs/networks.md; the published ``RowSharNotReducRef``).

Everything here works in projection orientation on the backbone's F x G x G map (F = 8, G = 144 for the
published network); ``RowRefNet`` (models/row_net.py) flips the outputs to label orientation.

1. Row tensor: the map folded per row, (B, F*G, G) with channel index c*G + w (``b c h w -> b (c w) h``).
2. Stage 1: per lane i, two branches Conv1d(F*G -> hidden) -> BatchNorm1d -> Conv1d(hidden -> n), no activation:
   ``ext`` (n = 2, [lane, no lane] per row) and ``cls`` (n = G, the lane's column in each row).
3. Refinement, per frame: lane i exists when the mean over rows of P(lane) > ``threshold``. Every lane's
   F x G x (2o+1) strip around its argmax column per row (zero padding beyond the map) becomes one token
   (Linear, plus the lane's fixed embedding); the tokens of the existing lanes attend to each other (pre-norm
   Transformer blocks, LayerNorm, Linear back to the strip size) and are written back into their strips, lanes in
   id order (a later lane overwrites an earlier one where strips overlap).
4. Stage 2: the same branches with their own weights on the refined map; decoding (``decode_to_label``).

All of it runs batched (gathers and one scatter, no Python loop over rows or frames, no data-dependent shape: no
host sync); for every frame it gives the published per-row loop's numbers: the tokens of lanes that do not exist
are computed but masked out of the attention and never written back.

Published quirks kept (``faithful=True``, the default): the write-back reuses a stale loop variable, so the k-th
existing lane of a frame (k = 0, 1, ...) is written back in rows 0 .. G-2-k only (row G-1 never). ``faithful=False``
writes every row. The lane embeddings are a fixed random buffer (``lane_embeddings``), as in the published code
where they are plain tensors that are neither saved nor trained; a published checkpoint's are replayed by
models/official.py.
"""

from __future__ import annotations

import copy

import torch
from torch import Tensor, nn

from klane.models.backbones.gfc import TransformerBlock


def row_branch(in_features: int, hidden: int, out_features: int) -> nn.Sequential:
    """Conv1d(in -> hidden, k=1) -> BatchNorm1d -> Conv1d(hidden -> out, k=1), no activation (published layout)."""
    return nn.Sequential(nn.Conv1d(in_features, hidden, 1), nn.BatchNorm1d(hidden), nn.Conv1d(hidden, out_features, 1))


class RowBranches(nn.Module):
    """One stage's ``ext`` and ``cls`` branches for ``num_lanes`` lanes.

    (B, F, G, G) map -> its row tensor (``row_tensor``) -> (ext logits (B, K, G, 2) [lane, no lane], cls logits
    (B, K, G, G) over columns).
    """

    def __init__(self, in_features: int, hidden: int, rows: int, num_lanes: int):
        super().__init__()
        self.ext = nn.ModuleList(row_branch(in_features, hidden, 2) for _ in range(num_lanes))
        self.cls = nn.ModuleList(row_branch(in_features, hidden, rows) for _ in range(num_lanes))

    def forward(self, fmap: Tensor) -> tuple[Tensor, Tensor]:
        rows = row_tensor(fmap)  # (B, F*G, G)
        ext = torch.stack([branch(rows) for branch in self.ext], 1)  # (B, K, 2, G)
        cls = torch.stack([branch(rows) for branch in self.cls], 1)  # (B, K, G cols, G rows)
        return ext.transpose(-1, -2), cls.transpose(-1, -2)  # (B, K, G, 2), (B, K, G rows, G cols)

    def folded(self) -> FoldedRowBranches:
        """The same stage as one affine map per row (eval statistics; inference only)."""
        return FoldedRowBranches(self)


def row_tensor(fmap: Tensor) -> Tensor:
    """(B, F, G, G) -> (B, F*G, G), channel c*G + w for row h (``b c h w -> b (c w) h``)."""
    b, f, h, w = fmap.shape
    return fmap.transpose(-1, -2).reshape(b, f * w, h)


def _branch_affine(branch: nn.Sequential) -> tuple[Tensor, Tensor]:
    """Conv1d -> BatchNorm1d (eval) -> Conv1d as (W (out, in), b (out,)) in float64."""
    conv_in, bn, conv_out = branch
    scale = bn.weight.detach().double() / torch.sqrt(bn.running_var.double() + bn.eps)  # (hidden,)
    w1 = conv_in.weight.detach().double()[..., 0] * scale[:, None]  # (hidden, in)
    b1 = (conv_in.bias.detach().double() - bn.running_mean.double()) * scale + bn.bias.detach().double()
    w2 = conv_out.weight.detach().double()[..., 0]  # (out, hidden)
    return w2 @ w1, w2 @ b1 + conv_out.bias.detach().double()


class FoldedRowBranches(nn.Module):
    """``RowBranches`` folded into one matrix (F*G, K * (2 + G)): the two convs and the BatchNorm of every branch
    are linear in eval mode, so a stage is one matmul. Same outputs as the unfolded stage to float rounding."""

    def __init__(self, stage: RowBranches):
        super().__init__()
        mats, biases = zip(*(_branch_affine(b) for b in [*stage.ext, *stage.cls]), strict=True)
        ref = stage.ext[0][0].weight
        self.num_lanes = len(stage.ext)
        self.register_buffer("weight", torch.cat(mats).T.contiguous().to(ref.dtype))  # (F*G, K*2 + K*G)
        self.register_buffer("bias", torch.cat(biases).to(ref.dtype))  # (K*2 + K*G,)

    def forward(self, fmap: Tensor) -> tuple[Tensor, Tensor]:
        b, f, g, w = fmap.shape
        k = self.num_lanes
        rows = fmap.transpose(1, 2).reshape(b * g, f * w)  # row h's features c*G + w: the row tensor, one copy
        out = torch.addmm(self.bias, rows, self.weight)  # (B*G, K*2 + K*G)
        out = out.reshape(b, g, -1)  # (B, G rows, K*2 + K*G)
        ext = out[..., : 2 * k].reshape(b, g, k, 2).transpose(1, 2)  # (B, K, G, 2)
        cls = out[..., 2 * k :].reshape(b, g, k, g).transpose(1, 2)  # (B, K, G rows, G cols), columns contiguous
        return ext, cls


class LaneCorrelator(nn.Module):
    """Lane tokens (B, K, T) -> pre-norm Transformer blocks (attention only where ``allowed``) -> LayerNorm ->
    Linear T -> strip size. ``blocks[j].attn.attend`` is the explain hook of the lane attention."""

    def __init__(self, dim: int, depth: int, heads: int, dim_head: int, mlp_dim: int, out_features: int):
        super().__init__()
        self.blocks = nn.ModuleList(TransformerBlock(dim, heads, dim_head, mlp_dim) for _ in range(depth))
        self.norm = nn.LayerNorm(dim, eps=1e-5)
        self.out = nn.Linear(dim, out_features)

    def forward(self, tokens: Tensor, allowed: Tensor) -> Tensor:
        for block in self.blocks:
            tokens = block(tokens, allowed)
        return self.out(self.norm(tokens))  # (B, K, out_features)


def gather_strips(padded: Tensor, cols: Tensor, width: int) -> Tensor:
    """Strips of ``width`` padded columns starting at ``cols``: padded (B, F, G, G + width - 1), cols (B, K, G)
    -> (B, K, F, G, width) (strip j of lane i in row h = padded[:, :, h, cols[i, h] + j])."""
    b, f, g, wp = padded.shape
    k = cols.shape[1]
    index = cols.unsqueeze(-1) + torch.arange(width, device=cols.device)  # (B, K, G, S)
    source = padded.unsqueeze(1).expand(b, k, f, g, wp)  # (B, K, F, G, Wp), no copy
    return source.gather(-1, index.unsqueeze(2).expand(b, k, f, g, width))  # (B, K, F, G, S)


def write_back(padded: Tensor, strips: Tensor, cols: Tensor, writes: Tensor) -> Tensor:
    """``padded`` with the lanes' new strips written into their columns where ``writes``; a later lane wins.

    Args:
        padded: (B, F, G, Wp) map; strips: (B, K, F, G, S) new values of every lane; cols: (B, K, G) first padded
            column of each lane's strip; writes: (B, K, G) bool, whether lane i writes its strip in row h (a lane
            that does not exist writes no row).
    Returns:
        (B, F, G, Wp): each written cell takes the value of the highest lane id writing it, as the published loop
        (lanes written in id order, each overwriting the earlier ones) leaves it. One scatter per lane (K of them,
        each over every frame and row at once), into a copy with one spare column that takes the rows a lane does
        not write.
    """
    b, f, g, wp = padded.shape
    k, s = cols.shape[1], strips.shape[-1]
    strips = strips.to(padded.dtype)  # under autocast the lane Transformer's output is bf16, the map may not be
    out = nn.functional.pad(padded, (0, 1))  # (B, F, G, Wp + 1)
    span = torch.arange(s, device=cols.device)
    for i in range(k):  # lane order: a later lane overwrites an earlier one
        index = torch.where(writes[:, i, :, None], cols[:, i, :, None] + span, wp)  # (B, G, S); wp: the spare column
        out.scatter_(-1, index.unsqueeze(1).expand(b, f, g, s), strips[:, i])
    return out[..., :wp]


def write_rows(exists: Tensor, rows: int, faithful: bool) -> Tensor:
    """(B, K) bool lane existence -> (B, K, G) bool rows written back. Faithful: the k-th existing lane of a frame
    writes rows 0 .. G-2-k (the published stale loop bound); otherwise every row of an existing lane."""
    row = torch.arange(rows, device=exists.device)
    if not faithful:
        return exists.unsqueeze(-1).expand(*exists.shape, rows)
    rank = exists.long().cumsum(1) - 1  # (B, K) k of each existing lane
    return exists.unsqueeze(-1) & (row < rows - 1 - rank.unsqueeze(-1))


def decode_to_label(ext_prob: Tensor, cls_prob: Tensor, cols: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """The published decoding of one stage, written straight into label orientation (no flip of the maps).

    Lane i sits in (projection) row h at the argmax column of ``cls_prob`` where argmax ``ext_prob`` is "lane"
    (index 0; a tie counts as lane, as torch.argmax picks the first). ``cols``: that argmax (B, K, G) when the
    caller has it already.

    Args:
        ext_prob: (B, K, G, 2); cls_prob: (B, K, G, G); projection orientation.
    Returns:
        (conf (B, G, G) 0/1 float, scores (B, K + 1, G, G)), label orientation: ``scores``' lane channels are the
        published 7-channel map's (1 where lane i picked the cell), background = 1 - conf. The argmax at a conf
        cell is the lowest lane id that picked it (as the published decode), and background everywhere else (the
        published map's background channel is conf itself, which makes every non-lane cell argmax to lane 0).
    """
    b, k, g, w = cls_prob.shape
    in_row = ext_prob[..., 0] >= ext_prob[..., 1]  # (B, K, G) projection rows
    col = cls_prob.max(-1).indices if cols is None else cols  # (B, K, G); the first max, as argmax (2x faster)
    index = (w - 1 - col).flip(-1).unsqueeze(-1)  # label row r = projection row G-1-r, column c = W-1-c
    lanes = cls_prob.new_zeros(b, k, g, w).scatter(-1, index, in_row.flip(-1).unsqueeze(-1).to(cls_prob.dtype))
    conf = lanes.amax(1)
    return conf, torch.cat([lanes, (1.0 - conf).unsqueeze(1)], 1)


class RowRefHead(nn.Module):
    """(B, F, G, G) backbone map (projection orientation) -> raw dict, projection orientation:
    "ext1"/"ext2" (B, K, G, 2) and "cls1"/"cls2" (B, K, G, G) logits of both stages, their softmax as
    "ext1_prob" ... "cls2_prob", "cols1" (B, K, G) the stage-1 argmax column per lane and row, "exists" (B, K)
    bool (stage-1 lane existence, the lanes refined) and "refined" (B, F, G, G), the map stage 2 sees.

    Args (the published values are klane.config.model.RowRefHeadConfig's defaults):
        in_channels: F, channels of the backbone map; rows: G, its side; hidden: branch width; num_lanes: K;
        threshold: existence threshold on the mean P(lane); off_grid: o, the strip is 2o+1 columns; token_dim: T;
        depth, heads, dim_head, mlp_dim: the lane Transformer; faithful: keep the published write-back rows (see
        the module docstring).
    """

    def __init__(
        self,
        *,
        in_channels: int,
        rows: int,
        hidden: int,
        num_lanes: int,
        threshold: float,
        off_grid: int,
        token_dim: int,
        depth: int,
        heads: int,
        dim_head: int,
        mlp_dim: int,
        faithful: bool,
    ):
        super().__init__()
        self.rows, self.num_lanes, self.threshold = rows, num_lanes, threshold
        self.off_grid, self.faithful = off_grid, faithful
        strip = in_channels * rows * (2 * off_grid + 1)
        self.stage1 = RowBranches(in_channels * rows, hidden, rows, num_lanes)
        self.to_token = nn.Linear(strip, token_dim)
        self.register_buffer("lane_embeddings", torch.randn(num_lanes, token_dim))  # fixed, as published
        self.correlator = LaneCorrelator(token_dim, depth, heads, dim_head, mlp_dim, strip)
        self.stage2 = RowBranches(in_channels * rows, hidden, rows, num_lanes)

    row_tensor = staticmethod(row_tensor)

    def refine(self, fmap: Tensor, ext_prob: Tensor, cols: Tensor) -> tuple[Tensor, Tensor]:
        """Stage-1 existence probabilities and columns -> (refined map (B, F, G, G), exists (B, K) bool).

        Every lane of every frame becomes a token (one batched pass, no data-dependent shapes, so no host sync);
        a masked attention does what the published per-frame loop over the existing lanes does: an existing lane
        attends to the existing lanes of its own frame only, a lane that does not exist attends to itself and is
        never written back, so its token changes nothing (the same outputs as packing the existing lanes)."""
        b, f, g, _ = fmap.shape
        k, o, s = self.num_lanes, self.off_grid, 2 * self.off_grid + 1
        exists = ext_prob[..., 0].mean(-1) > self.threshold  # (B, K)
        padded = nn.functional.pad(fmap, (o, o))  # (B, F, G, G + 2o), zeros beyond the map
        strips = gather_strips(padded, cols, s)  # (B, K, F, G, S): strip of row h starts at padded column cols
        tokens = self.to_token(strips.flatten(2)) + self.lane_embeddings  # (B, K, T); (c, h, w) order per lane
        own = torch.eye(k, dtype=torch.bool, device=exists.device)  # (K, K)
        allowed = exists.unsqueeze(1) | own  # (B, K query, K key): existing keys of the frame, and itself
        new = self.correlator(tokens, allowed).reshape(b, k, f, g, s)  # (B, K, F, G, S)
        written = write_back(padded, new, cols, write_rows(exists, g, self.faithful))
        return written[..., o : o + g], exists  # (B, F, G, G)

    def forward(self, fmap: Tensor) -> dict[str, Tensor]:
        if fmap.shape[-1] != self.rows or fmap.shape[-2] != self.rows:
            raise ValueError(f"RowRef head expects a {self.rows} x {self.rows} map, got {tuple(fmap.shape[-2:])}")
        raw: dict[str, Tensor] = {}
        raw["ext1"], raw["cls1"] = self.stage1(fmap)
        raw["ext1_prob"], raw["cls1_prob"] = raw["ext1"].softmax(-1), raw["cls1"].softmax(-1)
        raw["cols1"] = raw["cls1_prob"].max(-1).indices  # (B, K, G) stage-1 column per lane and row (the first max)
        raw["refined"], raw["exists"] = self.refine(fmap, raw["ext1_prob"], raw["cols1"])
        raw["ext2"], raw["cls2"] = self.stage2(raw["refined"])
        raw["ext2_prob"], raw["cls2_prob"] = raw["ext2"].softmax(-1), raw["cls2"].softmax(-1)
        return raw

    def fused(self) -> RowRefHead:
        """An inference-only copy whose two stages are folded into one matmul each (``FoldedRowBranches``)."""
        head = copy.deepcopy(self).eval()
        head.stage1, head.stage2 = self.stage1.folded(), self.stage2.folded()
        return head
