"""Global feature correlators (docs/networks.md): patchify -> linear to N_h -> blocks -> unflatten -> 1x1 conv to C_out.

Patches are p x p (8 by default); a patch is flattened in (row-in-patch, col-in-patch, channel) order and tokens
are ordered row-major over the patch grid. The unflatten is the exact inverse with N_h / p^2 channels.
With ``out_conv=False`` (the published RowRef network) there is no 1x1 conv: the output is the unflattened
N_h / p^2 x H x W map itself.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn


def patchify(x: Tensor, p: int) -> Tensor:
    """(B, C, H, W) -> (B, (H/p)*(W/p), p*p*C), each patch flattened in (row, col, channel) order."""
    b, c, h, w = x.shape
    x = x.reshape(b, c, h // p, p, w // p, p)  # (B, C, h, p1, w, p2)
    x = x.permute(0, 2, 4, 3, 5, 1)  # (B, h, w, p1, p2, C)
    return x.reshape(b, (h // p) * (w // p), p * p * c)  # (B, L, p*p*C)


def unpatchify(tokens: Tensor, p: int, h: int, w: int) -> Tensor:
    """(B, L, p*p*c) -> (B, c, h*p, w*p): the inverse of ``patchify`` for an h x w patch grid."""
    b, _, d = tokens.shape
    c = d // (p * p)
    x = tokens.reshape(b, h, w, p, p, c)  # (B, h, w, p1, p2, c)
    x = x.permute(0, 5, 1, 3, 2, 4)  # (B, c, h, p1, w, p2)
    return x.reshape(b, c, h * p, w * p)  # (B, c, H, W)


class Attention(nn.Module):
    """Multi-head self-attention: one bias-free linear to q, k, v (in that order), softmax(q k^T * d^-0.5) via the
    ``attend`` submodule (explain hook), output linear with bias."""

    def __init__(self, dim: int, heads: int, dim_head: int):
        super().__init__()
        inner = heads * dim_head
        self.heads, self.dim_head = heads, dim_head
        self.scale = dim_head**-0.5
        self.qkv = nn.Linear(dim, 3 * inner, bias=False)
        self.attend = nn.Softmax(dim=-1)
        self.proj = nn.Linear(inner, dim)

    def forward(self, x: Tensor, allowed: Tensor | None = None) -> Tensor:
        """x (B, L, dim); ``allowed`` optional (B, L, L) bool, query i may attend to key j (every row needs one)."""
        b, n, _ = x.shape
        h, d = self.heads, self.dim_head  # explicit sizes: L may be 0 (a RowRef batch in which no lane exists)
        qkv = self.qkv(x).reshape(b, n, 3, h, d).permute(2, 0, 3, 1, 4)  # (3, B, heads, L, d)
        q, k, v = qkv[0], qkv[1], qkv[2]
        dots = torch.matmul(q, k.transpose(-1, -2)) * self.scale  # (B, heads, L, L)
        if allowed is not None:
            dots = dots.masked_fill(~allowed.unsqueeze(1), float("-inf"))
        attn = self.attend(dots)  # (B, heads, L, L)
        out = torch.matmul(attn, v).transpose(1, 2).reshape(b, n, h * d)  # (B, L, heads*d)
        return self.proj(out)


class FeedForward(nn.Module):
    """Linear dim -> hidden, exact GELU, linear hidden -> dim."""

    def __init__(self, dim: int, hidden: int):
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.act = nn.GELU()
        self.fc2 = nn.Linear(hidden, dim)

    def forward(self, x: Tensor) -> Tensor:
        return self.fc2(self.act(self.fc1(x)))


class TransformerBlock(nn.Module):
    """Pre-norm ViT block: x + MHSA(LN(x)), then x + FF(LN(x)). (B, L, N_h) -> (B, L, N_h)."""

    def __init__(self, dim: int, heads: int, dim_head: int, mlp_dim: int):
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, eps=1e-5)
        self.attn = Attention(dim, heads, dim_head)
        self.norm2 = nn.LayerNorm(dim, eps=1e-5)
        self.ff = FeedForward(dim, mlp_dim)

    def forward(self, x: Tensor, allowed: Tensor | None = None) -> Tensor:
        x = x + self.attn(self.norm1(x), allowed)
        return x + self.ff(self.norm2(x))


class MixerBlock(nn.Module):
    """MLP-Mixer block: x + TokenMix(LN(x)) (MLP over the L tokens), then x + ChannelMix(LN(x))."""

    def __init__(self, dim: int, num_tokens: int, token_mlp_dim: int, mlp_dim: int):
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, eps=1e-5)
        self.token_mix = FeedForward(num_tokens, token_mlp_dim)
        self.norm2 = nn.LayerNorm(dim, eps=1e-5)
        self.channel_mix = FeedForward(dim, mlp_dim)

    def forward(self, x: Tensor) -> Tensor:
        x = x + self.token_mix(self.norm1(x).transpose(1, 2)).transpose(1, 2)  # mix over L
        return x + self.channel_mix(self.norm2(x))


class _GFC(nn.Module):
    """Shared GFC parts: patch embedding, unflatten (``tokens_to_map``) and the 1x1 output conv (absent with
    ``out_conv=False``: then ``out_channels`` is N_h / p^2 and ``c_out`` is unused)."""

    def __init__(
        self, *, in_channels: int, grid_size: int, patch_size: int, hidden_dim: int, c_out: int, out_conv: bool
    ):
        super().__init__()
        p = patch_size
        if grid_size % p:
            raise ValueError(f"grid size {grid_size} is not a multiple of the patch size {p}")
        if hidden_dim % (p * p):
            raise ValueError(
                f"hidden_dim {hidden_dim} is not a multiple of patch_size^2 = {p * p} (needed by the unflatten)"
            )
        self.patch_size = p
        self.grid = grid_size // p
        self.num_tokens = self.grid * self.grid
        self.hidden_dim = hidden_dim
        self.patch_embed = nn.Linear(p * p * in_channels, hidden_dim)
        self.out_conv = nn.Conv2d(hidden_dim // (p * p), c_out, 1) if out_conv else None
        self.out_channels = c_out if out_conv else hidden_dim // (p * p)

    def map_to_tokens(self, x: Tensor) -> Tensor:
        """(B, C, H, W) -> patch tokens (B, L, N_h) (position embedding added by GFC-T)."""
        if x.shape[-1] != self.grid * self.patch_size or x.shape[-2] != self.grid * self.patch_size:
            raise ValueError(f"GFC expects a {self.grid * self.patch_size}^2 map, got {tuple(x.shape[-2:])}")
        return self.patch_embed(patchify(x, self.patch_size))  # (B, L, N_h)

    def tokens_to_map(self, tokens: Tensor) -> Tensor:
        """(B, L, N_h) -> (B, N_h / p^2, H, W): the network's own unflatten."""
        return unpatchify(tokens, self.patch_size, self.grid, self.grid)

    def forward_tokens(self, x: Tensor) -> Tensor:
        raise NotImplementedError

    def forward(self, x: Tensor) -> Tensor:
        fmap = self.tokens_to_map(self.forward_tokens(x))  # (B, N_h / p^2, H, W)
        return fmap if self.out_conv is None else self.out_conv(fmap)  # (B, C_out, H, W)


class GFCTransformer(_GFC):
    """GFC-T: learned position embedding (1, L, N_h) after the patch linear, ``depth`` pre-norm ViT blocks, no class
    token, no final norm."""

    def __init__(
        self,
        *,
        in_channels: int,
        grid_size: int,
        patch_size: int,
        hidden_dim: int,
        depth: int,
        heads: int,
        dim_head: int,
        mlp_dim: int,
        c_out: int,
        out_conv: bool,
    ):
        super().__init__(
            in_channels=in_channels,
            grid_size=grid_size,
            patch_size=patch_size,
            hidden_dim=hidden_dim,
            c_out=c_out,
            out_conv=out_conv,
        )
        self.pos_embedding = nn.Parameter(torch.empty(1, self.num_tokens, hidden_dim))
        nn.init.trunc_normal_(self.pos_embedding, std=0.02)
        self.blocks = nn.ModuleList(TransformerBlock(hidden_dim, heads, dim_head, mlp_dim) for _ in range(depth))

    def forward_tokens(self, x: Tensor) -> Tensor:
        t = self.map_to_tokens(x) + self.pos_embedding  # (B, L, N_h)
        for block in self.blocks:
            t = block(t)
        return t


class GFCMixer(_GFC):
    """GFC-M: no position embedding, ``depth`` Mixer blocks, a final LayerNorm before the unflatten."""

    def __init__(
        self,
        *,
        in_channels: int,
        grid_size: int,
        patch_size: int,
        hidden_dim: int,
        depth: int,
        token_mlp_dim: int | None,
        mlp_dim: int,
        c_out: int,
        out_conv: bool,
    ):
        super().__init__(
            in_channels=in_channels,
            grid_size=grid_size,
            patch_size=patch_size,
            hidden_dim=hidden_dim,
            c_out=c_out,
            out_conv=out_conv,
        )
        token_mlp_dim = token_mlp_dim or 4 * self.num_tokens
        self.blocks = nn.ModuleList(
            MixerBlock(hidden_dim, self.num_tokens, token_mlp_dim, mlp_dim) for _ in range(depth)
        )
        self.norm = nn.LayerNorm(hidden_dim, eps=1e-5)

    def forward_tokens(self, x: Tensor) -> Tensor:
        t = self.map_to_tokens(x)  # (B, L, N_h)
        for block in self.blocks:
            t = block(t)
        return self.norm(t)
