"""Stand-ins for the trainer tests: a tiny conv net and a deterministic fake dataset (no files, no real models)."""

from __future__ import annotations

import contextlib
import os
import signal
import time

import numpy as np
import torch
from torch import nn

from klane.io import FrameRecord


class TinyNet(nn.Module):
    """(B, 3, 144, 144) 'proj' -> conf (B, 144, 144) probability and cls_logits (B, 7, 144, 144)."""

    input_kind = "proj"

    def __init__(self, width: int = 8):
        super().__init__()
        self.body = nn.Sequential(nn.Conv2d(3, width, 3, padding=1), nn.ReLU(), nn.Conv2d(width, 8, 1))

    def forward(self, batch):
        x = batch["proj"]
        if x.shape[-1] != 144:  # a real (B, 3, 1152, 1152) projection: pool to the grid first
            x = torch.nn.functional.avg_pool2d(x, x.shape[-1] // 144)  # (B, 3, 144, 144)
        x = self.body(x)  # (B, 8, 144, 144)
        return {"conf": torch.sigmoid(x[:, 0]), "cls_logits": x[:, 1:]}


@contextlib.contextmanager
def crash_after(items: int, split: str | None = None):
    """FakeLaneDataset raises RuntimeError("simulated crash") once ``items`` items (of ``split``, or of any split)
    were served: a run killed in its data pipeline, at a step the test knows."""
    original, served = FakeLaneDataset.__getitem__, {"n": 0}

    def failing(self, i):
        if split is None or self.records[0].split == split:
            served["n"] += 1
            if served["n"] > items:
                raise RuntimeError("simulated crash")
        return original(self, i)

    FakeLaneDataset.__getitem__ = failing
    try:
        yield
    finally:
        FakeLaneDataset.__getitem__ = original


def make_label(i: int, grid: int = 144) -> np.ndarray:
    label = np.full((grid, grid + 6), 255, np.uint8)
    for lane, col in enumerate((40 + i % 5, 70 + i % 3, 100 - i % 4)):
        label[:, col * grid // 144] = lane + 1
    for k in range(6):
        label[:, grid + k] = 255 if k in (1, 2, 3) else k
    return label


_SERVED = {"n": 0}


def _kill_once() -> None:
    """``TRAIN_FAKES_KILL="RANK:N:MARKER:WHAT"``: the process of rank RANK, serving its (N+1)-th train or test item
    while MARKER does not exist, creates MARKER and SIGKILLs itself (WHAT "rank") or the whole job (WHAT "job": its
    launcher, every rank that served an item, then itself, as a SLURM preemption would; torchrun starts each rank
    in a session of its own, so no process group holds them all): a rank or a job killed mid-epoch, once."""
    spec = os.environ.get("TRAIN_FAKES_KILL")
    if not spec:
        return
    rank, n, marker, what = spec.split(":")
    me = os.environ.get("RANK", "0")
    if _SERVED["n"] == 0:
        with open(f"{marker}.pid{me}", "w") as f:
            f.write(str(os.getpid()))
    _SERVED["n"] += 1
    if me != rank or _SERVED["n"] <= int(n) or os.path.exists(marker):
        return
    open(marker, "w").close()
    if what == "job":
        os.kill(os.getppid(), signal.SIGKILL)  # the launcher first: nothing restarts the job
        folder, name = os.path.split(marker)
        for entry in os.listdir(folder or "."):
            if entry.startswith(f"{name}.pid") and entry != f"{name}.pid{me}":
                with contextlib.suppress(OSError, ValueError), open(os.path.join(folder, entry)) as f:
                    os.kill(int(f.read()), signal.SIGKILL)
    os.kill(os.getpid(), signal.SIGKILL)


class FakeLaneDataset(torch.utils.data.Dataset):
    """``n`` frames of a ``grid`` x ``grid`` label grid: 'proj' (3, 144, 144) for TinyNet at 144 (it pools real
    inputs), else the (3, 8 * grid, 8 * grid) projection a klane network of that grid size takes."""

    def __init__(self, split: str, kind: str = "proj", n: int = 12, delay: float = 0.0, seed: int = 0, grid: int = 144):
        self.n, self.delay, self.seed, self.grid = n, delay, seed, grid
        conditions = [("daylight", "urban", "occ0"), ("night", "highway", "curve", "occ1")]
        self.records = [
            FrameRecord(seq="seq_1", ts=f"{split}{i:04d}", split=split, conditions=conditions[i % 2], num_lanes=3)
            for i in range(n)
        ]

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, i: int):
        _kill_once()
        if self.delay:
            time.sleep(self.delay)
        g = self.grid
        label = make_label(i + self.seed, g)
        rng = np.random.default_rng(i + 1000 * self.seed)
        side = 144 if g == 144 else 8 * g
        proj = rng.normal(0, 0.1, (3, side, side)).astype(np.float32)
        proj[1] += np.kron(label[:, :g] != 255, np.ones((side // g, side // g))) * 1.0
        return {"proj": proj, "label": label, "index": i}


def make_dataset(split: str, kind: str = "proj", val_n: int | None = None, **kwargs) -> FakeLaneDataset:
    """The fake split; ``val_n`` frames in the test split when given (else ``n``, as in training)."""
    if split != "train" and val_n is not None:
        kwargs["n"] = val_n
    return FakeLaneDataset(split, kind, seed=0 if split == "train" else 1, **kwargs)


def make_tree(root, n_train: int = 2, n_test: int = 2, num_points: int = 3000, seed: int = 0):
    """A tiny K-Lane tree written with klane.io: binary clouds with bright lane stripes, labels, test descriptions."""
    from pathlib import Path

    from klane import labels
    from klane.io import TestDescription, write_label, write_pcd, write_test_descriptions
    from klane.io.index import frame_paths

    rng = np.random.default_rng(seed)
    root = Path(root)
    descs = []
    for i in range(n_train + n_test):
        split = "train" if i < n_train else "test"
        ts = f"{1616000000000000 + i * 1000:015d}"[-15:]
        paths = frame_paths(root, "seq_1", ts, split)
        lanes = {2: np.array([[1.0, 1.7 + 0.1 * i], [45.0, 1.7 + 0.1 * i]]), 3: np.array([[1.0, -1.8], [45.0, -1.8]])}
        x = rng.uniform(0.5, 46, num_points)
        y = rng.uniform(-11, 11, num_points)
        inten = rng.uniform(0, 8, num_points)
        for k, (lane, line) in enumerate(lanes.items()):
            sl = slice(k * 300, (k + 1) * 300)
            y[sl] = line[0, 1] + rng.normal(0, 0.03, 300)
            inten[sl] = 60.0
        points = {
            "x": x.astype(np.float32),
            "y": y.astype(np.float32),
            "z": np.full(num_points, -1.5, np.float32),
            "intensity": inten.astype(np.float32),
            "reflectivity": (inten * 100).astype(np.float32),
        }
        write_pcd(paths["pc"], points, data="binary")
        write_label(paths["label"], labels.rasterize_polylines(lanes))
        if split == "test":
            descs.append(TestDescription(ts, 2, ("daylight", "urban", "occ0")))
    write_test_descriptions(root / "description_frames_test.txt", descs)
    return root
