"""An independent, deliberately plain re-implementation of the PUBLISHED LLDN-GFC forward pass (docs/networks.md),
written directly on a published-layout state dict (functional torch ops, explicit loops over patches), so the
tests can check that klane's model + klane.compat.load_official give the same outputs."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F


def _bn(x, sd, prefix):
    return F.batch_norm(
        x,
        sd[prefix + "running_mean"],
        sd[prefix + "running_var"],
        sd[prefix + "weight"],
        sd[prefix + "bias"],
        training=False,
        eps=1e-5,
    )


def _resnet_layer(x, sd, prefix, first_stride, first_dilation, dilation):
    i = 0
    while f"{prefix}.{i}.conv1.weight" in sd:
        p = f"{prefix}.{i}."
        stride = first_stride if i == 0 else 1
        d = first_dilation if i == 0 else dilation
        identity = x
        if p + "downsample.0.weight" in sd:
            identity = _bn(F.conv2d(x, sd[p + "downsample.0.weight"], stride=stride), sd, p + "downsample.1.")
        out = F.relu(_bn(F.conv2d(x, sd[p + "conv1.weight"], stride=stride, padding=d, dilation=d), sd, p + "bn1."))
        out = _bn(F.conv2d(out, sd[p + "conv2.weight"], padding=d, dilation=d), sd, p + "bn2.")
        x = F.relu(out + identity)
        i += 1
    return x


def reference_forward(sd: dict, proj: torch.Tensor, heads: int = 16, patch: int = 8) -> dict:
    """Published forward: proj (B, 3, 8G, 8G) -> {"conf": (B, G, G), "cls_logits": (B, 7, G, G)} label orientation."""
    fmap = reference_gfc_map(sd, proj, heads, patch)
    f = F.conv2d(fmap, sd["backbone.shared_mlp.weight"], sd["backbone.shared_mlp.bias"])
    conf = F.conv2d(
        F.conv2d(f, sd["heads.conf_predictor.0.weight"], sd["heads.conf_predictor.0.bias"]),
        sd["heads.conf_predictor.1.weight"],
        sd["heads.conf_predictor.1.bias"],
    )
    cls = F.conv2d(
        F.conv2d(f, sd["heads.class_predictor.0.weight"], sd["heads.class_predictor.0.bias"]),
        sd["heads.class_predictor.1.weight"],
        sd["heads.class_predictor.1.bias"],
    )
    return {"conf": torch.sigmoid(conf[:, 0]).flip(-2, -1), "cls_logits": cls.flip(-2, -1)}


def reference_gfc_map(sd: dict, proj: torch.Tensor, heads: int = 16, patch: int = 8) -> torch.Tensor:
    """Published projector + GFC-T up to the unflatten: proj (B, 3, 8G, 8G) -> (B, N_h / p^2, G, G), projection
    orientation (the RowRef head's input; the grid-seg network adds its shared_mlp conv)."""
    r = "pcencoder.resnet.model."
    x = F.relu(_bn(F.conv2d(proj, sd[r + "conv1.weight"], stride=2, padding=3), sd, r + "bn1."))
    x = F.max_pool2d(x, 3, stride=2, padding=1)
    x = _resnet_layer(x, sd, r + "layer1", 1, 1, 1)
    x = _resnet_layer(x, sd, r + "layer2", 2, 1, 1)
    x = _resnet_layer(x, sd, r + "layer3", 1, 1, 2)  # stride replaced by dilation (first block keeps dilation 1)
    x = F.conv2d(x, sd["pcencoder.resnet.out.weight"])  # (B, 64, G, G)

    b, _c, g, _ = x.shape
    n = g // patch
    patches = []
    for i in range(n):  # patch rows, then patch cols: tokens row-major
        for j in range(n):
            piece = x[:, :, i * patch : (i + 1) * patch, j * patch : (j + 1) * patch]  # (B, C, p, p)
            patches.append(piece.permute(0, 2, 3, 1).reshape(b, -1))  # (row, col, channel) order
    t = torch.stack(patches, dim=1)  # (B, L, p*p*C)
    t = F.linear(t, sd["backbone.to_patch_embedding.1.weight"], sd["backbone.to_patch_embedding.1.bias"])
    t = t + sd["backbone.pos_embedding"]
    dim = t.shape[-1]
    k = 0
    while f"backbone.transformer.layers.{k}.0.norm.weight" in sd:
        p = f"backbone.transformer.layers.{k}."
        h = F.layer_norm(t, (dim,), sd[p + "0.norm.weight"], sd[p + "0.norm.bias"], eps=1e-5)
        qkv = F.linear(h, sd[p + "0.fn.to_qkv.weight"])
        q, kk, v = qkv.chunk(3, dim=-1)
        heads_out = []
        d = q.shape[-1] // heads
        for hh in range(heads):
            sl = slice(hh * d, (hh + 1) * d)
            att = torch.softmax(q[..., sl] @ kk[..., sl].transpose(-1, -2) * d**-0.5, dim=-1)
            heads_out.append(att @ v[..., sl])
        h = F.linear(torch.cat(heads_out, dim=-1), sd[p + "0.fn.to_out.0.weight"], sd[p + "0.fn.to_out.0.bias"])
        t = t + h
        h = F.layer_norm(t, (dim,), sd[p + "1.norm.weight"], sd[p + "1.norm.bias"], eps=1e-5)
        h = F.linear(h, sd[p + "1.fn.net.0.weight"], sd[p + "1.fn.net.0.bias"])
        h = 0.5 * h * (1.0 + torch.erf(h / math.sqrt(2.0)))  # exact GELU
        t = t + F.linear(h, sd[p + "1.fn.net.3.weight"], sd[p + "1.fn.net.3.bias"])
        k += 1
    c8 = dim // (patch * patch)
    fmap = torch.zeros(b, c8, g, g, dtype=t.dtype)
    for i in range(n):
        for j in range(n):
            cell = t[:, i * n + j].reshape(b, patch, patch, c8).permute(0, 3, 1, 2)  # (B, c8, p, p)
            fmap[:, :, i * patch : (i + 1) * patch, j * patch : (j + 1) * patch] = cell
    return fmap


def random_official_state(keys: list[tuple[str, tuple, str]], seed: int = 0) -> dict:
    """Random tensors of the listed shapes, scaled so that activations stay O(1) through the network."""
    g = torch.Generator().manual_seed(seed)
    sd = {}
    for key, shape, dtype in keys:
        if dtype == "int64":
            sd[key] = torch.randint(0, 1000, shape, generator=g, dtype=torch.int64)
        elif key.endswith("running_var"):
            sd[key] = torch.rand(shape, generator=g) + 0.5
        elif key.endswith(("running_mean", "bias")) or "pos_embedding" in key:
            sd[key] = 0.1 * torch.randn(shape, generator=g)
        elif len(shape) == 1:  # BN / LN weights
            sd[key] = 1.0 + 0.1 * torch.randn(shape, generator=g)
        else:
            fan_in = math.prod(shape[1:])
            sd[key] = torch.randn(shape, generator=g) / math.sqrt(fan_in)
    return sd


def read_key_list(path) -> list[tuple[str, tuple, str]]:
    keys = []
    with open(path, encoding="utf-8") as f:
        lines = f.readlines()
    for line in lines:
        if line.startswith("#") or not line.strip():
            continue
        key, shape, dtype = line.rstrip("\n").split("\t")
        keys.append((key, () if shape == "scalar" else tuple(int(s) for s in shape.split("x")), dtype))
    return keys
