"""An independent, deliberately plain re-implementation of the PUBLISHED RowRef head (``RowSharNotReducRef``,
docs/networks.md, the row-wise lane correlation head), written from the spec and the published code's behaviour, not from
klane's implementation: functional torch ops on a published-layout state dict, explicit Python loops over frames,
lanes and rows, the stale write-back loop bound reproduced literally, the published decode arrays and loss.

Also the published construction order (real torch modules, built in the published Detector's order after
``torch.manual_seed``) to check klane's replay of the unsaved lane embeddings.
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from tests.models.reference import _bn


# ---------------------------------------------------------------- forward
def _branch(sd, prefix, rows):
    """Conv1d -> BatchNorm1d (eval) -> Conv1d of one published branch: rows (B, F*G, G) -> (B, n, G)."""
    h = _bn(F.conv1d(rows, sd[prefix + "0.weight"], sd[prefix + "0.bias"]), sd, prefix + "1.")
    return F.conv1d(h, sd[prefix + "2.weight"], sd[prefix + "2.bias"])


def _row_tensor(fmap):
    """'b c h w -> b (c w) h', built channel by channel."""
    return torch.cat([fmap[:, c].transpose(1, 2) for c in range(fmap.shape[1])], dim=1)


def _stage(sd, names, rows, num_lanes):
    out = {}
    for i in range(num_lanes):
        ext = _branch(sd, f"heads.{names[0]}_{i}.", rows)  # (B, 2, G)
        cls = _branch(sd, f"heads.{names[1]}_{i}.", rows)  # (B, W, H)
        out[f"{names[0]}_{i}"] = torch.softmax(ext.permute(0, 2, 1), dim=2)  # (B, H, 2)
        out[f"{names[1]}_{i}"] = torch.softmax(cls.permute(0, 2, 1), dim=2)  # (B, H, W)
    return out


def _lane_transformer(sd, tokens, heads):
    """The published tr_lane_correlator on (1, K', T) tokens -> (1, K', strip)."""
    p = "heads.tr_lane_correlator."
    dim = tokens.shape[-1]
    j = 0
    x = tokens
    while f"{p}0.layers.{j}.0.norm.weight" in sd:
        q = f"{p}0.layers.{j}."
        h = F.layer_norm(x, (dim,), sd[q + "0.norm.weight"], sd[q + "0.norm.bias"], eps=1e-5)
        qq, kk, vv = F.linear(h, sd[q + "0.fn.to_qkv.weight"]).chunk(3, dim=-1)
        d = qq.shape[-1] // heads
        outs = []
        for hh in range(heads):
            sl = slice(hh * d, (hh + 1) * d)
            att = torch.softmax(qq[..., sl] @ kk[..., sl].transpose(-1, -2) * d**-0.5, dim=-1)
            outs.append(att @ vv[..., sl])
        x = x + F.linear(torch.cat(outs, -1), sd[q + "0.fn.to_out.0.weight"], sd[q + "0.fn.to_out.0.bias"])
        h = F.layer_norm(x, (dim,), sd[q + "1.norm.weight"], sd[q + "1.norm.bias"], eps=1e-5)
        h = F.linear(h, sd[q + "1.fn.net.0.weight"], sd[q + "1.fn.net.0.bias"])
        h = 0.5 * h * (1.0 + torch.erf(h / math.sqrt(2.0)))
        x = x + F.linear(h, sd[q + "1.fn.net.3.weight"], sd[q + "1.fn.net.3.bias"])
        j += 1
    x = F.layer_norm(x, (dim,), sd[p + "1.weight"], sd[p + "1.bias"], eps=1e-5)
    return F.linear(x, sd[p + "2.weight"], sd[p + "2.bias"])


def _decode(out, ext_name, cls_name, num_lanes):
    """The published get_conf_and_cls_dict arrays: conf (B, H, W), cls (B, K+1, H, W) with the background
    channel set to 1 AT lane cells (its quirk)."""
    b, h, w = out[f"{cls_name}_0"].shape
    conf = np.zeros((b, h, w))
    cls = np.zeros((b, num_lanes + 1, h, w))
    for ib in range(b):
        for c in range(num_lanes):
            is_lane = torch.argmax(out[f"{ext_name}_{c}"][ib], dim=1).numpy()
            for r in range(h):
                if is_lane[r] == 0:
                    col = torch.argmax(out[f"{cls_name}_{c}"][ib, r, :]).item()
                    cls[ib, c, r, col] = 1.0
                    cls[ib, num_lanes, r, col] = 1.0
    conf[np.where(cls[:, num_lanes] == 1.0)] = 1.0
    return conf, cls


def reference_row_head(sd, fmap, emb, faithful=True, heads=16, threshold=0.3, off_grid=2, num_lanes=6) -> dict:
    """Published head on fmap (B, F, G, G), projection orientation, eval mode; emb (K, T) the lane embeddings.

    Returns the published out_dict entries ("ext_i", "cls_i", "ext2_i", "cls2_i"; probabilities), "exists"
    (list per frame of the existing lane ids), "decoded" = the published stage-2 (conf, cls) arrays and
    "decoded_1" the stage-1 ones (projection orientation), and "refined", the map stage 2 sees.
    """
    fmap = fmap.clone()
    b, f, g, w = fmap.shape
    out = _stage(sd, ("ext", "cls"), _row_tensor(fmap), num_lanes)
    zeros = torch.zeros(b, f, g, off_grid)
    pad = torch.cat([zeros, fmap, zeros], dim=3)
    exists = []
    for ib in range(b):
        lanes, tokens, corrs = [], [], []
        for c in range(num_lanes):
            if torch.mean(out[f"ext_{c}"][ib, :, 0]) > threshold:
                lanes.append(c)
                corr = torch.argmax(out[f"cls_{c}"][ib], dim=1)
                corrs.append(corr)
                strip = torch.zeros(f, g, 2 * off_grid + 1)
                for idx_h in range(g):
                    col = int(corr[idx_h]) + off_grid
                    strip[:, idx_h, :] = pad[ib, :, idx_h, col - off_grid : col + off_grid + 1]
                tok = F.linear(strip.reshape(-1), sd["heads.to_token.1.weight"], sd["heads.to_token.1.bias"])
                tokens.append(tok + emb[c])
        exists.append(lanes)
        if tokens:
            new = _lane_transformer(sd, torch.stack(tokens)[None], heads)[0]  # (K', strip)
            new = new.reshape(len(tokens), f, g, 2 * off_grid + 1)
            stale = g - 1  # the published gather loop leaves idx_h = G - 1 behind
            for k, corr in enumerate(corrs):
                bound = stale if faithful else g
                for idx_h in range(bound):
                    col = int(corr[idx_h]) + off_grid
                    pad[ib, :, idx_h, col - off_grid : col + off_grid + 1] = new[k, :, idx_h, :]
                    stale = idx_h  # ``for idx_h in range(idx_h)`` rebinds it to the last row written
    refined = pad[:, :, :, off_grid : off_grid + w]
    out.update(_stage(sd, ("ext2", "cls2"), _row_tensor(refined), num_lanes))
    out["decoded"] = _decode(out, "ext2", "cls2", num_lanes)  # the published 'conf' / 'cls' (stage 2)
    out["decoded_1"] = _decode(out, "ext", "cls", num_lanes)  # ... 'conf_1' / 'cls_1' (stage 1)
    out["exists"], out["refined"] = exists, refined
    return out


# ---------------------------------------------------------------- loss
def reference_row_loss(probs: dict, label: np.ndarray, num_lanes=6, lambda_cls=1.0) -> float:
    """The published loss on published-style probabilities (projection orientation, "ext_i" (B, H, 2) ...) and a
    (B, G, G) label grid in LABEL orientation (flipped here as the published label_formatting does)."""
    b, g, _ = label.shape
    flipped = label[:, ::-1, ::-1]  # y_idx = G-1-i, x_idx = G-1-j
    cls_lb = np.where(flipped == 255, 6, flipped)
    eps = 1e-12
    total = 0.0
    for ext_name, cls_name in (("ext", "cls"), ("ext2", "cls2")):
        ext_loss, cls_loss, n_rows = 0.0, 0.0, 0
        for c in range(num_lanes):
            count = (cls_lb == c).sum(axis=2)  # (B, H)
            onehot = np.zeros((b, g, 2))
            onehot[..., 0][count == 1] = 1.0
            onehot[..., 1][count == 0] = 1.0
            ext_loss += -float((torch.tensor(onehot) * torch.log(probs[f"{ext_name}_{c}"].double() + eps)).sum())
            ib, ih = np.where(onehot[..., 0] == 1.0)
            n_rows += len(ih)
            lane_map = torch.tensor((cls_lb == c).astype(np.float64))
            cls_loss += -float((lane_map[ib, ih] * torch.log(probs[f"{cls_name}_{c}"][ib, ih].double() + eps)).sum())
        total += ext_loss / (num_lanes * g) + lambda_cls * cls_loss / n_rows
    return total


# ---------------------------------------------------------------- the published construction order
def _published_resnet(block: str, layers, width: int) -> nn.Module:
    """The published ResNet (stem + layer1..3, layer3's stride replaced by dilation) with its init loop."""

    class Basic(nn.Module):
        expansion = 1

        def __init__(self, c_in, planes, stride, downsample, dilation):
            super().__init__()
            self.conv1 = nn.Conv2d(c_in, planes, 3, stride, dilation, dilation=dilation, bias=False)
            self.bn1 = nn.BatchNorm2d(planes)
            self.relu = nn.ReLU()
            self.conv2 = nn.Conv2d(planes, planes, 3, 1, dilation, dilation=dilation, bias=False)
            self.bn2 = nn.BatchNorm2d(planes)
            self.downsample = downsample

    class Bottle(nn.Module):
        expansion = 4

        def __init__(self, c_in, planes, stride, downsample, dilation):
            super().__init__()
            self.conv1 = nn.Conv2d(c_in, planes, 1, bias=False)
            self.bn1 = nn.BatchNorm2d(planes)
            self.conv2 = nn.Conv2d(planes, planes, 3, stride, dilation, dilation=dilation, bias=False)
            self.bn2 = nn.BatchNorm2d(planes)
            self.conv3 = nn.Conv2d(planes, planes * 4, 1, bias=False)
            self.bn3 = nn.BatchNorm2d(planes * 4)
            self.relu = nn.ReLU()
            self.downsample = downsample

    cls = Basic if block == "basic" else Bottle
    net = nn.Module()
    net.conv1 = nn.Conv2d(3, width, 7, 2, 3, bias=False)
    net.bn1 = nn.BatchNorm2d(width)
    state = {"inplanes": width, "dilation": 1}

    def make_layer(planes, blocks, stride, dilate):
        previous = state["dilation"]
        if dilate:
            state["dilation"] *= stride
            stride = 1
        downsample = None
        if stride != 1 or state["inplanes"] != planes * cls.expansion:
            downsample = nn.Sequential(
                nn.Conv2d(state["inplanes"], planes * cls.expansion, 1, stride, bias=False),
                nn.BatchNorm2d(planes * cls.expansion),
            )
        mods = [cls(state["inplanes"], planes, stride, downsample, previous)]
        state["inplanes"] = planes * cls.expansion
        mods += [cls(state["inplanes"], planes, 1, None, state["dilation"]) for _ in range(1, blocks)]
        return nn.Sequential(*mods)

    net.layer1 = make_layer(width, layers[0], 1, False)
    net.layer2 = make_layer(2 * width, layers[1], 2, False)
    net.layer3 = make_layer(4 * width, layers[2], 2, True)
    for m in net.modules():
        if isinstance(m, nn.Conv2d):
            nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
    net.out_channels = state["inplanes"]
    return net


def published_construction_embeddings(
    seed=2021,
    block="basic",
    layers=(3, 4, 6),
    width=64,
    enc_out=64,
    grid=144,
    patch=8,
    dim=512,
    depth=3,
    heads=16,
    dim_head=64,
    mlp=2048,
    row_hidden=512,
    off_grid=2,
    token_dim=1024,
    num_lanes=6,
) -> torch.Tensor:
    """Build the published Detector's modules in its order after torch.manual_seed(seed); return emb_0..K-1.
    The global RNG state is restored afterwards."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        nn.Conv2d(144, 144, 3, 3)  # Detector.conv1
        resnet = _published_resnet(block, layers, width)
        nn.Conv2d(resnet.out_channels, enc_out, 1, bias=False)  # ResNetWrapper.out
        nn.Linear(patch * patch * enc_out, dim)  # to_patch_embedding
        nn.Parameter(torch.randn(1, (grid // patch) ** 2, dim))  # pos_embedding
        for _ in range(depth):
            nn.LayerNorm(dim)
            nn.Linear(dim, heads * dim_head * 3, bias=False)
            nn.Linear(heads * dim_head, dim)
            nn.LayerNorm(dim)
            nn.Linear(dim, mlp)
            nn.Linear(mlp, dim)
        f = dim // (patch * patch)
        for _ in range(num_lanes):
            for n in (2, grid):  # ext_i then cls_i
                nn.Sequential(
                    nn.Conv1d(f * grid, row_hidden, 1), nn.BatchNorm1d(row_hidden), nn.Conv1d(row_hidden, n, 1)
                )
        nn.Linear((2 * off_grid + 1) * grid * f, token_dim)  # to_token
        return torch.stack([torch.randn(token_dim) for _ in range(num_lanes)])
