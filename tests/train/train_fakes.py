"""Stand-ins for the trainer tests: a tiny conv net and a deterministic fake dataset (no files, no real models)."""

from __future__ import annotations

import time
from types import SimpleNamespace

import numpy as np
import torch
from torch import nn


class TinyNet(nn.Module):
    """(B, 3, 144, 144) 'proj' -> conf (B, 144, 144) probability and cls_logits (B, 7, 144, 144)."""

    input_kind = "proj"

    def __init__(self, width: int = 8):
        super().__init__()
        self.body = nn.Sequential(nn.Conv2d(3, width, 3, padding=1), nn.ReLU(), nn.Conv2d(width, 8, 1))

    def forward(self, batch):
        x = self.body(batch["proj"])  # (B, 8, H, W)
        return {"conf": torch.sigmoid(x[:, 0]), "cls_logits": x[:, 1:]}


def make_label(i: int) -> np.ndarray:
    label = np.full((144, 150), 255, np.uint8)
    for lane, col in enumerate((40 + i % 5, 70 + i % 3, 100 - i % 4)):
        label[:, col] = lane + 1
    for k in range(6):
        label[:, 144 + k] = 255 if k in (1, 2, 3) else k
    return label


class FakeLaneDataset(torch.utils.data.Dataset):
    def __init__(self, split: str, kind: str = "proj", n: int = 12, delay: float = 0.0, seed: int = 0):
        self.n, self.delay, self.seed = n, delay, seed
        conditions = [("daylight", "urban", "occ0"), ("night", "highway", "curve", "occ1")]
        self.records = [
            SimpleNamespace(ts=f"{split}{i:04d}", seq="seq_1", split=split, conditions=conditions[i % 2], num_lanes=3,
                            paths={}, has=lambda kind: False)
            for i in range(n)
        ]

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, i: int):
        if self.delay:
            time.sleep(self.delay)
        label = make_label(i + self.seed)
        rng = np.random.default_rng(i + 1000 * self.seed)
        proj = rng.normal(0, 0.1, (3, 144, 144)).astype(np.float32)
        proj[1] += (label[:, :144] != 255) * 1.0
        return {"proj": proj, "label": label, "index": i}


def make_dataset(split: str, kind: str = "proj", **kwargs) -> FakeLaneDataset:
    return FakeLaneDataset(split, kind, seed=0 if split == "train" else 1, **kwargs)
