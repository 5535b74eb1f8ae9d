"""How long a checkpoint stalls training: the synchronous write (klane <= 0.2: serialise + write + fsync in the
training loop) beside the background write (the training thread only takes the snapshot; klane.train.checkpointing).

    python bench/bench_ckpt.py [--name proj28-gfc-t3-rowref] [--repeats 2]

The state is the trainer's: the network's weights and Adam's two moments (the RowRef network's last.pt is ~700 MB).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import torch

from klane.models import build
from klane.models.checkpoint import write_checkpoint
from klane.train.checkpointing import CheckpointWriter, snapshot


def _state(name: str) -> dict:
    model = build(name)
    opt = torch.optim.Adam(model.parameters(), lr=1e-4)
    for p in model.parameters():
        p.grad = torch.zeros_like(p)
    opt.step()
    return {"model": model.state_dict(), "optimizer": opt.state_dict(), "step": 1}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--name", default="proj28-gfc-t3-rowref")
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args()
    state = _state(args.name)
    size = sum(t.numel() * t.element_size() for t in _tensors(state))
    sync, stall, total = [], [], []
    with tempfile.TemporaryDirectory(prefix="klane-bench-ckpt-") as tmp:
        path = Path(tmp) / "last.pt"
        writer = CheckpointWriter(background=True)
        for _ in range(args.repeats):
            start = time.perf_counter()
            write_checkpoint(path, state, overwrite=True)
            sync.append(time.perf_counter() - start)
            start = time.perf_counter()
            writer.write(path, snapshot(state))
            stall.append(time.perf_counter() - start)
            writer.wait()
            total.append(time.perf_counter() - start)
    print(f"{args.name}: checkpoint of {size / 1e6:.0f} MB (weights + Adam moments), best of {args.repeats}")
    print(f"  synchronous write (training waits):        {min(sync):.2f} s")
    print(
        f"  background write: training waits for the   {min(stall):.2f} s snapshot; the file is complete after "
        f"{min(total):.2f} s"
    )


def _tensors(obj):
    if isinstance(obj, torch.Tensor):
        yield obj
    elif isinstance(obj, dict):
        for v in obj.values():
            yield from _tensors(v)
    elif isinstance(obj, (list, tuple)):
        for v in obj:
            yield from _tensors(v)


if __name__ == "__main__":
    main()
