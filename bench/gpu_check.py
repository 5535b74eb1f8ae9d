"""One short check of klane on a GPU machine (under 5 minutes on one H100), also runnable on a CPU (``--quick``).

    bench/gpu_check.sh [--quick] [--data-root KLane] [--device cuda]

Prints, each with the device it ran on:
1. loader: frames/s of DataLoader workers from a warm cache (sparse vs dense) and host bytes moved per frame, and
   the cold path (ASCII parse + projection) with 1 and 2 workers (bench/bench_loader.py);
2. inference FPS of the fused network at batch 1 and 8, fp32 and bf16 (proj28-gfc-t3; ``--quick``: the demo
   network at batch 1 and 2);
3. train steps/s of the same network at batch 4 (``--quick``: 2) in the trainer's precision ("auto": bf16 on
   CUDA), channels-last and TF32 on CUDA, the trainer's step (klane.train.trainer) on random inputs;
4. fp32 vs bf16: decoded cells changed on the test frames, for the demo network trained on the tree by
   ``klane.train`` (the real loader, trainer and validation), and both F1s.

Without ``--data-root`` a tree is synthesised first (``klane synth --frames 8 --seed 0``).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from bench_loader import measure

from klane.cli import main as klane_main
from klane.config import apply_overrides, load_preset
from klane.eval.evaluate import score_frames
from klane.inference import inference_net
from klane.io import DatasetIndex, read_label
from klane.io.prediction import lane_ids
from klane.models import build, dummy_batch, load_checkpoint
from klane.models.losses import loss_for
from klane.models.runtime import (
    autocast,
    forward,
    grad_scaler,
    pick_device,
    resolve_precision,
    set_tf32,
    to_channels_last,
)
from klane.predict.network import NetworkPredictor
from klane.train import train


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _model(quick: bool, device: torch.device):
    cfg = load_preset("demo").model if quick else "proj28-gfc-t3"
    torch.manual_seed(0)
    return build(cfg).to(device)


def inference_fps(quick: bool, device: torch.device, batches: tuple[int, ...], iters: int) -> None:
    model = _model(quick, device).eval()
    net = inference_net(model, device, fuse=True)
    name = getattr(model, "name", "demo")
    for b in batches:
        inputs = dummy_batch(net, b, device)
        if device.type == "cuda":
            inputs = to_channels_last(inputs)
        for precision in ("fp32", "bf16"):
            for _ in range(3):
                forward(net, inputs, precision)
            _sync(device)
            start = time.perf_counter()
            for _ in range(iters):
                forward(net, inputs, precision)
            _sync(device)
            fps = b * iters / (time.perf_counter() - start)
            print(f"  {name} fused, batch {b}, {precision}: {fps:.1f} frames/s")


def train_steps(quick: bool, device: torch.device, batch: int, steps: int, label: np.ndarray) -> None:
    precision = resolve_precision("auto", device)
    cuda = device.type == "cuda"
    if cuda:
        torch.backends.cudnn.benchmark = True
        set_tf32(True)
    model = _model(quick, device).train()
    if cuda:
        model = model.to(memory_format=torch.channels_last)
    loss_fn = loss_for(model)
    opt = torch.optim.Adam(model.parameters(), lr=1e-4)
    scaler = grad_scaler(device, precision)
    inputs = dummy_batch(model, batch, device)
    if cuda:
        inputs = to_channels_last(inputs)
    labels = torch.from_numpy(np.stack([label] * batch))

    def step() -> torch.Tensor:
        with autocast(device, precision):
            out = {k: v.float() for k, v in model(inputs).items()}
            loss, _ = loss_fn(out, labels)
        opt.zero_grad(set_to_none=True)
        scaler.scale(loss).backward()
        scaler.step(opt)
        scaler.update()
        return loss.detach()

    for _ in range(2):
        step()
    _sync(device)
    start = time.perf_counter()
    for _ in range(steps):
        last = step()
    _sync(device)
    rate = steps / (time.perf_counter() - start)
    print(
        f"  {getattr(model, 'name', 'demo')} batch {batch}, {precision}: {rate:.2f} steps/s "
        f"({rate * batch:.1f} frames/s), last loss {float(last):.3f}"
    )


def bf16_cells(root: Path, device: torch.device, epochs: int, workdir: Path, ckpt: str | None = None) -> None:
    if ckpt is None:
        cfg = apply_overrides(
            load_preset("demo"),
            [
                f"data.data_root={str(root)!r}",
                f"train.epochs={epochs}",
                f"train.val_every={epochs}",
                "train.progress=False",
                f"data.cache_dir={str(workdir / 'cache')!r}",
                f"train.device={device.type!r}",
            ],
        )
        start = time.perf_counter()
        result = train(cfg, workdir / "run")
        print(
            f"  demo network trained {result.steps} steps in {time.perf_counter() - start:.1f} s "
            f"(validation conf F1 {result.best_f1:.2f})"
        )
        ckpt = str(workdir / "run" / "best.pt")
    model, _ = load_checkpoint(ckpt)
    records = [r for r in DatasetIndex(root).split("test") if r.has("label")]
    preds = {
        p: [NetworkPredictor(model, device=device, precision=p).predict(r) for r in records] for p in ("fp32", "bf16")
    }
    changed = lanes = flips = 0
    for a, b in zip(preds["fp32"], preds["bf16"]):
        ia, ib = lane_ids(a["conf"], a["cls"]), lane_ids(b["conf"], b["cls"])
        changed += int((ia != ib).sum())
        lanes += int((ia != 255).sum())
        flips += int(((a["conf"] > 0.5) != (b["conf"] > 0.5)).sum())
    f1 = {
        p: score_frames([(r, read_label(r.paths["label"]), x) for r, x in zip(records, v)]).total["conf"]
        for p, v in preds.items()
    }
    print(
        f"  fp32 vs bf16 on {len(records)} test frames ({len(records) * 144 * 144} cells, {lanes} fp32 lane cells): "
        f"{changed} decoded lane ids changed, {flips} conf > 0.5 decisions flipped; conf F1 fp32 {f1['fp32']:.3f}, "
        f"bf16 {f1['bf16']:.3f}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="CPU sizes: the demo network, small batches")
    parser.add_argument("--data-root", help="a K-Lane tree (default: synthesise 8 frames)")
    parser.add_argument("--device", default=None, help="cuda | cpu (default: cuda when available)")
    parser.add_argument("--epochs", type=int, default=None, help="demo training epochs for item 4")
    parser.add_argument("--ckpt", help="item 4 on this checkpoint (of a network for --data-root) instead of training")
    args = parser.parse_args()
    device = pick_device(args.device)
    quick = args.quick
    name = torch.cuda.get_device_name(device) if device.type == "cuda" else f"CPU ({torch.get_num_threads()} threads)"
    print(f"klane gpu_check on {device} ({name}), torch {torch.__version__}{', quick' if quick else ''}")
    with tempfile.TemporaryDirectory(prefix="klane-gpu-check-") as tmp:
        work = Path(tmp)
        root = Path(args.data_root) if args.data_root else work / "KLane"
        if not args.data_root:
            start = time.perf_counter()
            assert klane_main(["synth", str(root), "--frames", "8", "--seed", "0", "--no-camera"]) == 0
            print(f"synthesised {root} in {time.perf_counter() - start:.1f} s")
        print("1. loader")
        measure(
            str(root),
            epochs=10 if quick else 40,
            workers=(1,) if quick else (1, 2),
            cold_workers=(1, 2),
            device=str(device),
        )
        print("2. inference FPS")
        inference_fps(quick, device, (1, 2) if quick else (1, 8), iters=3 if quick else 30)
        print("3. train steps/s")
        record = next(r for r in DatasetIndex(root).split("train") if r.has("label"))
        train_steps(quick, device, 2 if quick else 4, 3 if quick else 20, read_label(record.paths["label"]))
        print("4. fp32 vs bf16")
        bf16_cells(root, device, args.epochs or (4 if quick else 40), work, args.ckpt)


if __name__ == "__main__":
    main()
