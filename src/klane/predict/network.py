"""A network as a klane.predict Predictor (torch): ``NetworkPredictor``, its DataLoader feed, and ``predict``, the
EvalReport of ``klane eval`` (scores, FPS, GFLOPs). The forward is klane.inference's, the one validation runs.

    report = predict(model, DatasetIndex(root), "test", "preds/")    # a network, fused
    print(report.table)
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.utils.data import DataLoader, Dataset

from klane.data import InputCache, collate, load_inputs
from klane.data.batches import input_kind
from klane.data.dataset import compact_pillars
from klane.inference import inference_net, predictions_from_outputs, run_batch
from klane.io import DatasetIndex, FrameRecord
from klane.io.prediction import Prediction
from klane.models.checkpoint import load_checkpoint
from klane.models.cost import count_flops, dummy_batch
from klane.models.runtime import check_precision, pick_device, resolve_precision
from klane.predict.predictor import Fed, Predictor
from klane.predict.split import EvalReport, report_split

__all__ = ["InputLoader", "NetworkPredictor", "feed_loader", "network_gflops", "predict"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class InputLoader:
    """The network input arrays of a frame (klane.data.load_inputs), picklable for DataLoader workers; ``sparse``:
    as the cache's sparse pieces (klane.data.sparse), made dense on the predictor's device."""

    kind: str
    cache_dir: str | None = None
    compact: bool = False
    sparse: bool = False

    def __call__(self, record: FrameRecord) -> dict[str, np.ndarray]:
        cache = InputCache(self.cache_dir) if self.cache_dir else None
        if self.compact and self.kind == "pillars":
            return compact_pillars(load_inputs(record, self.kind, cache))
        return load_inputs(record, self.kind, cache, sparse=self.sparse)


class _Frames(Dataset):
    """(position, loaded input) of each record, loaded by the predictor's picklable loader (DataLoader workers)."""

    def __init__(self, records: Sequence[FrameRecord], loader):
        self.records, self.loader = records, loader

    def __len__(self) -> int:
        return len(self.records)

    def __getitem__(self, i: int) -> tuple[int, Any]:
        return i, self.loader(self.records[i])


def _collate_frames(items: list[tuple[int, Any]]) -> tuple[list[int], dict]:
    """(positions, klane.data.collate of the inputs): a network's batch, collated in the loader's workers."""
    return [i for i, _ in items], collate([inp for _, inp in items])


def feed_loader(
    predictor: NetworkPredictor, records: Sequence[FrameRecord], batch_size: int = 1, workers: int = 0, warmup: int = 0
) -> Iterator[Fed]:
    """Batches of ``batch_size`` frames loaded and collated in ``workers`` DataLoader workers (pinned on CUDA), the
    forward here; ``warmup`` untimed forwards of the first batch."""
    loader = DataLoader(
        _Frames(records, predictor.loader),
        batch_size=batch_size,
        num_workers=workers,
        collate_fn=_collate_frames,
        pin_memory=predictor.device.type == "cuda",
        generator=torch.Generator().manual_seed(0),
    )
    for n, (positions, batch) in enumerate(loader):
        if n == 0 and warmup:
            predictor.warm_up(batch, warmup)
        before = predictor.forward_s
        preds = predictor.predict_batch(batch)
        yield positions, preds, predictor.forward_s - before


class NetworkPredictor(Predictor):
    """A network (fused when it supports ``fuse()``, channels-last on CUDA) in ``precision`` ("fp32" by default: the
    published evaluation's numbers; "bf16" / "fp16" autocast changes decoded cells, see docs/gpu.md). Batches run
    through klane.inference's ``run_batch``, the forward training validation runs.

    ``model`` stays the unfused module (for explain and GFLOPs of what was trained); ``net`` is what runs.
    """

    feed = staticmethod(feed_loader)

    def __init__(
        self,
        model: nn.Module,
        device: str | torch.device | None = None,
        fuse: bool = True,
        precision: str | bool = "fp32",
        cache_dir: str | None = None,
        compact: bool = False,
        name: str | None = None,
        *,
        amp: bool | None = None,
    ):
        super().__init__()
        self.device = pick_device(device)
        if amp is not None or isinstance(precision, bool):  # klane <= 0.2's amp: bf16 autocast on CUDA
            on = amp if amp is not None else precision
            precision = resolve_precision("auto" if on else "fp32", self.device)
        self.precision = check_precision(precision)
        self.model = model.eval()
        self.input_kind = input_kind(model)
        self.name = name or getattr(model, "name", None) or type(model).__name__
        self.net = inference_net(model, self.device, fuse)
        self.loader = InputLoader(self.input_kind, cache_dir, compact, sparse=True)

    @classmethod
    def from_checkpoint(
        cls, path: str | Path, device: str | None = None, fuse: bool = True, precision: str = "fp32"
    ) -> NetworkPredictor:
        """A klane checkpoint as a predictor named "<network> (<file name>)"."""
        model, ckpt = load_checkpoint(path)
        name = f"{ckpt['config']['model']['name']} ({Path(path).name})"
        return cls(model, device=device, fuse=fuse, precision=precision, name=name)

    def has_input(self, record: FrameRecord) -> bool:
        return record.has("pc") or (self.input_kind == "pillars" and record.has("bev_tensor"))

    def collate(self, inputs: list[dict[str, np.ndarray]]) -> dict[str, torch.Tensor]:
        return collate(inputs)

    def _sync(self) -> None:
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)

    def warm_up(self, batch: dict[str, torch.Tensor], iterations: int) -> None:
        """Run ``iterations`` untimed forwards of a collated batch (kernels compiled, caches warm) before FPS is
        measured."""
        for _ in range(iterations):
            run_batch(self.net, batch, self.device, self.precision)
        self._sync()

    def predict_batch(self, batch: dict[str, torch.Tensor]) -> list[Prediction]:
        """Predictions of a collated batch (``collate`` of ``loader`` outputs); the forward is timed."""
        self._sync()
        start = time.perf_counter()
        out = run_batch(self.net, batch, self.device, self.precision)
        self._sync()
        self.forward_s += time.perf_counter() - start
        self.frames += len(out["conf"])
        return predictions_from_outputs(out)


def network_gflops(predictor: NetworkPredictor) -> float | None:
    """GFLOPs of one frame of the network that runs (torch.utils.flop_counter, 2 FLOPs per multiply-add)."""
    try:
        device = next(predictor.net.parameters()).device
        return count_flops(predictor.net, dummy_batch(predictor.net, 1, device)) / 1e9
    except (RuntimeError, ValueError, TypeError, StopIteration) as exc:  # informative only: never fail an evaluation
        log.warning("could not count GFLOPs: %s", exc)
        return None


def predict(
    model_or_predictor,
    index: DatasetIndex | str | os.PathLike,
    split: str = "test",
    out_dir: str | os.PathLike | None = None,
    batch_size: int = 1,
    device: str | None = None,
    workers: int = 0,
    cache_dir: str | None = None,
    warmup: int = 3,
    fuse: bool = True,
    progress: bool = False,
    max_frames: int | None = None,
    compact_pillars: bool = False,
    precision: str = "fp32",
) -> EvalReport:
    """Run a network (or any Predictor) over the labelled frames of ``split``, write one prediction npz per frame
    into ``out_dir`` (if given), and score them.

    ``precision``: "fp32" (default: the published evaluation's numbers), "bf16" or "fp16" autocast.
    FPS counts only the prediction itself (after ``warmup`` iterations, with CUDA synchronisation).
    ``compact_pillars`` feeds pillar networks only their non-empty pillars (identical outputs, faster; FPS is then
    not comparable with full-tensor numbers).
    """
    if not isinstance(index, DatasetIndex):
        index = DatasetIndex(index)
    if isinstance(model_or_predictor, Predictor):
        predictor, gflops = model_or_predictor, None
    else:
        predictor = NetworkPredictor(
            model_or_predictor,
            device=device,
            fuse=fuse,
            precision=precision,
            cache_dir=cache_dir,
            compact=compact_pillars,
        )
        gflops = network_gflops(predictor)
    return report_split(
        predictor,
        index,
        split,
        out_dir,
        batch_size=batch_size,
        workers=workers,
        warmup=warmup,
        max_frames=max_frames,
        progress=progress,
        gflops=gflops,
    )
