"""Benchmark: the RowRef head alone (proj28-gfc-t3-rowref, full size), klane's batched head vs the published per-row
Python loop, on this CPU, batch 1 and 4, torch.inference_mode.

    python bench/bench_rowref.py [--batches 1 4] [--lanes 2 4 6] [--iters 5] [--threads 1 0]

``published_loop`` (below) is the published head's forward and its decode (``get_conf_and_cls_dict``, both
stages, as its Detector calls it in eval) step for step: per frame and existing lane, a Python loop over the rows
that cuts each strip with tensor index arithmetic, the same loop (with its stale bound) for the write-back, and
per-row argmax loops for the decode; it runs klane's modules, so both sides use the same weights (random, with
non-trivial BatchNorm statistics) and the same matmul kernels. klane's side is the head and its decode into the
public outputs (``head_outputs``), as ``model.head`` (unfused, what training uses) and ``model.fuse().head`` (each
stage folded into one matmul, what klane's eval and infer run).

The loop's cost grows with the lanes that exist in a frame (``--lanes`` makes lanes 0..L-1 exist and the others
not; K-Lane frames have 2 to 6): only existing lanes become its tokens. klane's head makes a token of every lane and
masks the absent ones out of the attention (no data-dependent shape, so no host sync mid-forward), so its cost is
that of 6 lanes whatever exists; the floor below still counts the existing lanes' tokens only. Prints, per thread count (``--threads``: 1 and torch's default), the best of --iters alternating runs after
a warm-up, the speed-ups, and the floor of the fused head: its two folded stage matmuls and the lane-Transformer
matmuls it shares with the loop, with the speed-up that floor allows ("x bound"). Checks that the outputs agree:
decoded map and lane ids cell for cell, row probabilities to float32 rounding (max |dp|).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from klane.models import build
from klane.models.heads.row_ref import RowRefHead
from klane.models.row_net import head_outputs


def _stage_probs(head: RowRefHead, branches, rows: torch.Tensor, names: tuple[str, str], out: dict) -> None:
    for i in range(head.num_lanes):
        out[f"{names[0]}_{i}"] = torch.softmax(branches.ext[i](rows).transpose(1, 2), dim=2)  # (B, H, 2)
        out[f"{names[1]}_{i}"] = torch.softmax(branches.cls[i](rows).transpose(1, 2), dim=2)  # (B, H, W)


def _decode(out: dict, ext: str, cls: str, k: int) -> tuple[np.ndarray, np.ndarray]:
    b, h, w = out[f"{cls}_0"].shape
    arr_conf, arr_cls = np.zeros((b, h, w)), np.zeros((b, k + 1, h, w))
    for ib in range(b):
        for c in range(k):
            is_lane = torch.argmax(out[f"{ext}_{c}"][ib, :], dim=1).detach().cpu().numpy()
            for r in range(h):
                if is_lane[r] == 0.0:
                    col = torch.argmax(out[f"{cls}_{c}"][ib, r, :]).detach().cpu().item()
                    arr_cls[ib, c, r, col] = 1.0
                    arr_cls[ib, k, r, col] = 1.0
    arr_conf[np.where(arr_cls[:, k] == 1.0)] = 1.0
    return arr_conf, arr_cls


def published_loop(head: RowRefHead, fmap: torch.Tensor) -> dict:
    """The published head + decode, loop for loop, on ``head``'s modules (faithful write-back)."""
    out: dict = {}
    _stage_probs(head, head.stage1, head.row_tensor(fmap), ("ext", "cls"), out)
    b_size, dim_feat, img_h, img_w = fmap.shape
    o = head.off_grid
    zeros = torch.zeros((b_size, dim_feat, img_h, o))
    pad = torch.cat([zeros, fmap, zeros.clone()], dim=3)
    exists = []
    for idx_b in range(b_size):
        lanes, tokens, corrs = [], [], []
        for idx_c in range(head.num_lanes):
            if torch.mean(out[f"ext_{idx_c}"][idx_b, :, 0]) > head.threshold:
                lanes.append(idx_c)
                corr_idxs = torch.argmax(out[f"cls_{idx_c}"][idx_b, :, :], dim=1)
                corrs.append(corr_idxs)
                strip = torch.zeros((dim_feat, img_h, 1 + 2 * o))
                for idx_h in range(img_h):
                    corr_idx = corr_idxs[idx_h] + o
                    strip[:, idx_h, :] = pad[idx_b, :, idx_h, corr_idx - o : corr_idx + o + 1]
                token = head.to_token(strip.reshape(-1)) + head.lane_embeddings[idx_c]
                tokens.append(token[None, None])
        exists.append(lanes)
        if tokens:
            t = torch.cat(tokens, dim=1)
            for block in head.correlator.blocks:
                t = block(t)
            t = head.correlator.out(head.correlator.norm(t)).reshape(1, len(tokens), dim_feat, img_h, 1 + 2 * o)
            for idx, corr_idxs in enumerate(corrs):
                for idx_h in range(idx_h):  # noqa: B020 - the published stale bound, on purpose
                    corr_idx = corr_idxs[idx_h] + o
                    pad[idx_b, :, idx_h, corr_idx - o : corr_idx + o + 1] = t[0, idx, :, idx_h, :]
    refined = pad[:, :, :, o : img_w + o]
    _stage_probs(head, head.stage2, head.row_tensor(refined), ("ext2", "cls2"), out)
    out["decoded"] = _decode(out, "ext2", "cls2", head.num_lanes)
    out["decoded_1"] = _decode(out, "ext", "cls", head.num_lanes)
    out["exists"] = exists
    return out


def _time(fns, iters: int) -> tuple[list[float], list]:
    """Best time of each callable over ``iters`` runs; runs alternate so that load from other processes hits all
    alike, and the best run is the one least disturbed by them (this machine is shared)."""
    times = [[] for _ in fns]
    with torch.inference_mode():
        outs = [fn() for fn in fns]  # warm-up
        for _ in range(iters):
            for i, fn in enumerate(fns):
                t0 = time.perf_counter()
                outs[i] = fn()
                times[i].append(time.perf_counter() - t0)
    return [min(t) for t in times], outs


def _check(out: dict, ref: dict, k: int) -> float:
    """Assert decoded map and lane ids equal the loop's (both stages); return the max abs difference of the stage-2
    row probabilities."""
    conf_1, _ = (torch.as_tensor(a, dtype=torch.float32).flip(-2, -1) for a in ref["decoded_1"])
    assert torch.equal(out["stage1_conf"], conf_1), "stage-1 decoded map differs"
    conf_ref, cls_ref = (torch.as_tensor(a, dtype=torch.float32).flip(-2, -1) for a in ref["decoded"])
    assert torch.equal(out["conf"], conf_ref), "decoded map differs"
    lane = conf_ref.bool()
    assert torch.equal(out["cls_logits"].argmax(1)[lane], cls_ref.argmax(1)[lane]), "lane ids differ"
    ext = torch.stack([ref[f"ext2_{i}"] for i in range(k)], 1)
    cls = torch.stack([ref[f"cls2_{i}"] for i in range(k)], 1)
    ext, cls = ext[..., 0].flip(-1), cls.flip(-2, -1)  # label orientation
    return max(float((out["row_ext"] - ext).abs().max()), float((out["row_cls"] - cls).abs().max()))


def _set_lanes(head: RowRefHead, lanes: int) -> None:
    """Stage-1 ext biases so that lanes 0..lanes-1 exist in every frame and the others in none."""
    with torch.no_grad():
        for i, branch in enumerate(head.stage1.ext):
            branch[2].bias.copy_(torch.tensor([3.0, -3.0]) if i < lanes else torch.tensor([-3.0, 3.0]))


def _floor_parts(fused: RowRefHead, fmap: torch.Tensor, lanes: int):
    """Callables for the two parts of the fused head that no implementation of the same maths avoids: the two
    folded stage matmuls (rows x F*G x K*(2+G), the fewest FLOPs the stages can take) and the lane Transformer path
    (strip -> token Linear, the blocks, Linear back) on the existing lanes' tokens, the same matmuls, weights and
    tokens as in the published loop."""
    b = fmap.shape[0]
    strips = torch.randn(b * lanes, fused.to_token.in_features)
    frame = torch.arange(b).repeat_interleave(lanes)
    same = (frame[None] == frame[:, None])[None]

    def stages():
        return fused.stage1(fmap), fused.stage2(fmap)

    def lane_transformer():
        return fused.correlator(fused.to_token(strips)[None], same)

    return stages, lane_transformer


def _table(model, args) -> None:
    head = model.head
    k = head.num_lanes
    print(
        f"RowRef head (proj28-gfc-t3-rowref, full size), torch {torch.__version__}, {torch.get_num_threads()} "
        f"threads, best of {args.iters} alternating runs"
    )
    print(
        f"{'batch':>5} {'lanes':>5} {'loop ms':>8} {'batched':>8} {'fused':>7} {'x batched':>9} {'x fused':>7} "
        f"{'stages':>7} {'lane-T':>7} {'x bound':>7} {'max |dp|':>8}"
    )
    for lanes in args.lanes:
        _set_lanes(head, lanes)
        fused = model.fuse().head
        for batch in args.batches:
            fmap = torch.randn(batch, 8, 144, 144, generator=torch.Generator().manual_seed(batch))
            stages, lane_t = _floor_parts(fused, fmap, lanes)
            (t_loop, t_ours, t_fused, t_lane, t_stages), (ref, ours, ours_fused, _, _) = _time(
                [
                    lambda fmap=fmap: published_loop(head, fmap),
                    lambda fmap=fmap: head_outputs(head(fmap)),
                    lambda fmap=fmap, fused=fused: head_outputs(fused(fmap)),
                    lane_t,
                    stages,
                ],  # parts after the head
                args.iters,
            )
            assert all(len(e) == lanes for e in ref["exists"])
            diff = max(_check(ours, ref, k), _check(ours_fused, ref, k))
            print(
                f"{batch:>5} {lanes:>5} {1e3 * t_loop:>8.1f} {1e3 * t_ours:>8.1f} {1e3 * t_fused:>7.1f} "
                f"{t_loop / t_ours:>9.1f} {t_loop / t_fused:>7.1f} {1e3 * t_stages:>7.1f} {1e3 * t_lane:>7.1f} "
                f"{t_loop / (t_stages + t_lane):>7.1f} {diff:>8.1e}"
            )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 4])
    parser.add_argument("--lanes", type=int, nargs="+", default=[2, 4, 6], help="lanes that exist per frame (1..6)")
    parser.add_argument("--iters", type=int, default=5)
    parser.add_argument(
        "--threads",
        type=int,
        nargs="+",
        default=[1, 0],
        help="torch thread counts to run with, one table each (0: torch's default)",
    )
    args = parser.parse_args()
    default_threads = torch.get_num_threads()
    torch.manual_seed(0)
    model = build("proj28-gfc-t3-rowref").eval()
    with torch.no_grad():
        for m in model.head.modules():  # non-trivial BN statistics, so that folding them is really exercised
            if isinstance(m, torch.nn.modules.batchnorm._BatchNorm):
                m.running_mean.uniform_(-0.1, 0.1)
                m.running_var.uniform_(0.5, 1.5)
    for threads in args.threads:
        torch.set_num_threads(threads or default_threads)
        _table(model, args)
    print("outputs: decoded map and lane ids identical to the published loop's for every frame (checked)")
    print(
        "stages: the two folded stage matmuls; lane-T: the lane Transformer path on the existing lanes' tokens "
        "(token Linear, blocks, Linear back: the loop's own matmuls); x bound = loop / (stages + lane-T), the "
        "speed-up if everything else in the fused head took no time"
    )


if __name__ == "__main__":
    main()
