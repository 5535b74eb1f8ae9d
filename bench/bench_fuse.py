"""Benchmark: unfused vs fused (model.fuse()) inference time of a network on this CPU, batch 1, torch.inference_mode.

    python bench/bench_fuse.py [--name proj28-gfc-t3] [--iters 3] [--threads N]

Prints both timings (median of --iters alternating runs after one warm-up), the speed-up ratio and the max abs difference of
the outputs (logits and confidence). Random weights with non-trivial BatchNorm statistics.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from klane.models import build, count_flops, dummy_batch


def _time_pair(models, batch, iters: int) -> tuple[list[float], list[dict]]:
    """Median time of each model; runs alternate between the models so that load from other processes on a
    shared machine hits both alike."""
    times = [[] for _ in models]
    with torch.inference_mode():
        outs = [m(batch) for m in models]  # warm-up
        for _ in range(iters):
            for i, m in enumerate(models):
                t0 = time.perf_counter()
                outs[i] = m(batch)
                times[i].append(time.perf_counter() - t0)
    return [statistics.median(t) for t in times], outs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--name", default="proj28-gfc-t3")
    parser.add_argument("--iters", type=int, default=3)
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    model = build(args.name)
    for m in model.modules():  # non-trivial BN statistics, so that folding them is really exercised
        if isinstance(m, torch.nn.modules.batchnorm._BatchNorm):
            m.running_mean.uniform_(-0.1, 0.1)
            m.running_var.uniform_(0.5, 1.5)
    model.eval()
    fused = model.fuse()
    batch = dummy_batch(model, 1)
    (t_unfused, t_fused), (ref, out) = _time_pair([model, fused], batch, args.iters)
    d_logits = (out["cls_logits"] - ref["cls_logits"]).abs().max().item()
    d_conf = (out["conf"] - ref["conf"]).abs().max().item()
    print(f"{args.name}: batch 1, {torch.get_num_threads()} threads, median of {args.iters}")
    print(f"unfused {t_unfused:.3f} s   fused {t_fused:.3f} s   speed-up {t_unfused / t_fused:.2f}x")
    with torch.device("meta"):
        meta = build(args.name).eval()
    meta_batch = dummy_batch(meta, 1, "meta")
    g_unfused, g_fused = count_flops(meta, meta_batch) / 1e9, count_flops(meta.fuse(), meta_batch) / 1e9
    print(f"GFLOPs per frame: unfused {g_unfused:.1f}, fused {g_fused:.1f}")
    print(f"max abs difference: cls_logits {d_logits:.2e}, conf {d_conf:.2e}")


if __name__ == "__main__":
    main()
