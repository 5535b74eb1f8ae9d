"""Predictors over a split: predictions of every frame (optionally written as ``<ts>.npz``), benchmark scores and
FPS; raw point clouds to lane polylines in metres (``klane infer``).

    report = predict(model, DatasetIndex(root), "test", "preds/")    # a network, fused
    print(report.table)
    run = run_split(HeuristicPredictor(), index, "test", "pred-heuristic", workers=2, score=False)
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset
from tqdm import tqdm

from klane.data import collate
from klane.engine.predictor import NetworkPredictor, Predictor
from klane.eval.evaluate import EvalResult, score_frames
from klane.eval.tables import render_table
from klane.geometry.labels import grid_to_polylines
from klane.io import DatasetIndex, FrameRecord, read_label
from klane.io.prediction import lane_cells, lane_ids, write_prediction
from klane.models.cost import count_flops, dummy_batch
from klane.outputs import check_output_folder
from klane.workers import run_tasks

log = logging.getLogger(__name__)


@dataclass
class SplitRun:
    """What ``run_split`` did: frames predicted (and written when it had an ``out_dir``), frames without the
    predictor's input, prediction time (s), and the benchmark result when it scored."""

    predicted: list[str]
    skipped: list[str]
    seconds: float
    result: EvalResult | None = None

    @property
    def fps(self) -> float | None:
        return len(self.predicted) / self.seconds if self.seconds > 0 else None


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


def _batched(predictor: Predictor, records, batch_size: int, workers: int, warmup: int, bar) -> Iterator:
    network = isinstance(predictor, NetworkPredictor)
    loader = DataLoader(_Frames(records, predictor.loader), batch_size=batch_size, num_workers=workers,
                        collate_fn=_collate_frames if network else list,
                        pin_memory=network and predictor.device.type == "cuda",
                        generator=torch.Generator().manual_seed(0))  # fmt: skip
    for n, got in enumerate(loader):
        if network:
            positions, inputs = got
        else:
            positions, inputs = [i for i, _ in got], [inp for _, inp in got]
        if n == 0 and warmup and hasattr(predictor, "warm_up"):
            predictor.warm_up(inputs, warmup)
        before = predictor.forward_s
        preds = predictor.predict_collated(inputs) if network else predictor.predict_batch(inputs)
        share = (predictor.forward_s - before) / len(positions)
        for i, pred in zip(positions, preds):
            yield records[i], pred, share
        if bar is not None:
            bar.update(len(positions))


def _predict_task(task: tuple[Predictor, FrameRecord, str | None, bool]) -> tuple[dict | None, float]:
    """One frame in a worker: load, predict, write; returns (prediction if wanted, prediction seconds)."""
    predictor, record, out_path, keep = task
    inputs = predictor.loader(record)
    before = predictor.forward_s
    pred = predictor.predict_batch([inputs])[0]
    if out_path is not None:
        write_prediction(out_path, pred["conf"], pred["cls"], pred.get("cls_logits"))
    return (pred if keep else None), predictor.forward_s - before


def run_split(predictor: Predictor, index: DatasetIndex, split: str = "test", out_dir: str | os.PathLike | None = None,
              *, score: bool = True, overwrite: bool = True, batch_size: int = 1, workers: int = 0, warmup: int = 0,
              max_frames: int | None = None, progress: bool = False) -> SplitRun:  # fmt: skip
    """Predict the frames of ``split`` and optionally write ``out_dir/<ts>.npz`` and score them.

    Args:
        predictor: any klane.engine Predictor.
        index: the tree's DatasetIndex.
        split: "train", "test" or "unlabelled".
        out_dir: prediction folder (created); None writes nothing.
        score: score against the labels (then only labelled frames are predicted).
        overwrite: replace existing prediction files (else FileExistsError naming the first, before any work).
        batch_size: frames per forward (batched predictors).
        workers: DataLoader workers (batched predictors) or worker processes (others; 0 and 1 run here).
        warmup: untimed forwards before the first batch (FPS after warm-up).
        max_frames: only the first N frames.
        progress: tqdm bar (CLI only).

    Raises:
        ValueError: no frame to predict (named split, root).
        FileExistsError: a prediction file exists and ``overwrite`` is False.
    """
    if batch_size < 1:
        raise ValueError(f"--batch-size {batch_size}: expected >= 1")
    if workers < 0:
        raise ValueError(f"--workers {workers}: expected >= 0")
    frames = [r for r in index.split(split) if r.has("label")] if score else list(index.split(split))
    if not frames:
        kind = "labelled " if score else ""
        raise ValueError(f"{index.root}: no {kind}{split!r} frames to predict")
    if max_frames is not None:
        frames = frames[:max_frames]
    records = [r for r in frames if predictor.has_input(r)]
    skipped = [r.ts for r in frames if not predictor.has_input(r)]
    if skipped:
        log.warning("%d %s frames have no input for %s and get no prediction (first: %s)", len(skipped), split,
                    predictor.name, skipped[0])  # fmt: skip
    out = Path(out_dir) if out_dir is not None else None
    if out is not None:  # refuse existing predictions and an unwritable folder before any work
        check_output_folder(out, [f"{r.ts}.npz" for r in records], overwrite=overwrite)
        out.mkdir(parents=True, exist_ok=True)
    items, seconds, predicted = [], 0.0, []
    if predictor.batched:
        bar = tqdm(total=len(records), unit="frame", desc=predictor.name, dynamic_ncols=True) if progress else None
        try:
            for record, pred, share in _batched(predictor, records, batch_size, workers, warmup, bar):
                if out is not None:
                    write_prediction(out / f"{record.ts}.npz", pred["conf"], pred["cls"], pred.get("cls_logits"))
                seconds += share
                predicted.append(record.ts)
                if score:
                    items.append((record, read_label(record.paths["label"]), pred))
        finally:
            if bar is not None:
                bar.close()
    else:
        tasks = [(predictor, r, None if out is None else str(out / f"{r.ts}.npz"), score) for r in records]
        results = run_tasks(_predict_task, tasks, workers=max(1, workers), progress=progress, desc=predictor.name,
                            chunksize=4)  # fmt: skip
        for record, (pred, share) in zip(records, results):
            seconds += share
            predicted.append(record.ts)
            if score:
                items.append((record, read_label(record.paths["label"]), pred))
    result = score_frames(items) if score else None
    return SplitRun(predicted, skipped, seconds, result)


@dataclass
class EvalReport:
    """What ``predict`` measured: the benchmark result, its JSON (benchmark schema + fps, gflops), the table."""

    result: EvalResult
    metrics: dict
    table: str
    fps: float | None
    gflops: float | None
    frames: int
    pred_dir: Path | None = None
    extra: dict = field(default_factory=dict)


def network_gflops(predictor: NetworkPredictor) -> float | None:
    """GFLOPs of one frame of the network that runs (torch.utils.flop_counter, 2 FLOPs per multiply-add)."""
    try:
        device = next(predictor.net.parameters()).device
        return count_flops(predictor.net, dummy_batch(predictor.net, 1, device)) / 1e9
    except (RuntimeError, ValueError, TypeError, StopIteration) as exc:  # informative only: never fail an evaluation
        log.warning("could not count GFLOPs: %s", exc)
        return None


def predict(model_or_predictor, index: DatasetIndex | str | os.PathLike, split: str = "test",
            out_dir: str | os.PathLike | None = None, batch_size: int = 1, device: str | None = None,
            workers: int = 0, cache_dir: str | None = None, warmup: int = 3, fuse: bool = True,
            progress: bool = False, max_frames: int | None = None, compact_pillars: bool = False,
            precision: str = "fp32") -> EvalReport:  # fmt: skip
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
        predictor = NetworkPredictor(model_or_predictor, device=device, fuse=fuse, precision=precision,
                                     cache_dir=cache_dir, compact=compact_pillars)  # fmt: skip
        gflops = network_gflops(predictor)
    run = run_split(predictor, index, split, out_dir, batch_size=batch_size, workers=workers, warmup=warmup,
                    max_frames=max_frames, progress=progress)  # fmt: skip
    result = run.result
    if run.fps is not None and math.isfinite(run.fps):
        result.fps = round(run.fps, 3)
    data = dict(result.to_json())
    data["fps"] = result.fps
    data["gflops"] = None if gflops is None else round(gflops, 3)
    table = render_table(result, name=predictor.name)
    return EvalReport(result, data, table, run.fps, gflops, len(run.predicted), Path(out_dir) if out_dir else None)


def lanes_of(prediction: dict[str, np.ndarray]) -> dict[int, np.ndarray]:
    """Lanes of one prediction as polylines: {lane id: (N, 2) x, y in metres, one point per grid row, ordered by
    x}, from the decoded lane ids (class where conf > 0.5)."""
    return grid_to_polylines(lane_ids(prediction["conf"], prediction["cls"]))


def infer_clouds(predictor: Predictor, pcd_paths: Sequence[str | os.PathLike],
                 pred_dir: str | os.PathLike | None = None, overwrite: bool = False) -> dict:  # fmt: skip
    """Predict raw point clouds. Returns {"model": name, "units": "m", "frames": [{"pcd", "lanes": {id: [[x, y],
    ...]}, "num_lanes", "lane_cells"}]} with x, y in metres (lidar frame, x forward, y left)."""
    frames = []
    for path in map(Path, pcd_paths):
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no such point cloud")
        pred = predictor.predict(FrameRecord(seq="", ts=path.stem, split="unlabelled", paths={"pc": path}))
        if pred_dir is not None:
            write_prediction(Path(pred_dir) / f"{path.stem}.npz", pred["conf"], pred["cls"], pred.get("cls_logits"),
                             overwrite=overwrite)
        lanes = lanes_of(pred)
        frames.append({
            "pcd": str(path),
            "num_lanes": len(lanes),
            "lane_cells": int(lane_cells(pred["conf"]).sum()),
            "lanes": {str(k): np.round(v, 3).tolist() for k, v in sorted(lanes.items())},
        })  # fmt: skip
    return {"model": predictor.name, "units": "m", "frames": frames}
