"""Predictors over a split: predictions of every frame (optionally written as ``<ts>.npz``), benchmark scores and
FPS; raw point clouds to lane polylines in metres (``klane infer``). No torch: a network's feed and forward come
with its predictor (klane.predict.network).

    run = run_split(HeuristicPredictor(), index, "test", "pred-heuristic", workers=2, score=False)
    report = report_split(HeuristicPredictor(), index, "test")    # scores, FPS and the table
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from tqdm import tqdm

from klane.config import check_field
from klane.errors import InputError
from klane.eval.evaluate import EvalResult, score_frames
from klane.eval.tables import render_lanes_table, render_table
from klane.io import DatasetIndex, FrameRecord, read_label
from klane.io.lanes import LANES_FORMAT, LANES_FORMAT_VERSION, frame_name, lanes_to_json, prediction_runs
from klane.io.prediction import lane_cells, write_prediction
from klane.outputs import check_output_folder
from klane.predict.predictor import Predictor

__all__ = ["EvalReport", "SplitRun", "eval_table", "infer_clouds", "report_split", "run_split"]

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


def split_frames(
    predictor: Predictor,
    index: DatasetIndex,
    split: str,
    score: bool,
    max_frames: int | None,
    shard: tuple[int, int] | None = None,
) -> tuple[list[FrameRecord], list[str]]:
    """(frames to predict, time stamps of the frames without the predictor's input) of ``split``: its labelled
    frames when scoring, the first ``max_frames``, every n-th of those from the i-th for ``shard`` (i, n).
    ValueError when the split has none."""
    frames = [r for r in index.split(split) if r.has("label")] if score else list(index.split(split))
    if not frames:
        kind = "labelled " if score else ""
        raise ValueError(f"{index.root}: no {kind}{split!r} frames to predict")
    if max_frames is not None:
        frames = frames[:max_frames]
    if shard is not None:
        frames = frames[shard[0] :: shard[1]]
    records = [r for r in frames if predictor.has_input(r)]
    skipped = [r.ts for r in frames if not predictor.has_input(r)]
    if skipped:
        log.warning(
            "%d %s frames have no input for %s and get no prediction (first: %s)",
            len(skipped),
            split,
            predictor.name,
            skipped[0],
        )
    return records, skipped


def run_split(
    predictor: Predictor,
    index: DatasetIndex,
    split: str = "test",
    out_dir: str | os.PathLike | None = None,
    *,
    score: bool = True,
    overwrite: bool = True,
    batch_size: int = 1,
    workers: int = 0,
    warmup: int = 0,
    max_frames: int | None = None,
    progress: bool = False,
    shard: tuple[int, int] | None = None,
) -> SplitRun:
    """Predict the frames of ``split`` and optionally write ``out_dir/<ts>.npz`` and score them.

    Args:
        predictor: any klane.predict Predictor; its ``feed`` brings the frames to its ``predict_batch``.
        index: the tree's DatasetIndex.
        split: "train", "test" or "unlabelled".
        out_dir: prediction folder (created); None writes nothing.
        score: score against the labels (then only labelled frames are predicted).
        overwrite: replace existing prediction files (else FileExistsError naming the first, before any work).
        batch_size: frames per batch.
        workers: DataLoader workers (a network) or worker processes (others; 0 and 1 run here).
        warmup: untimed passes over the first batch (FPS after warm-up).
        max_frames: only the first N frames.
        progress: tqdm bar (CLI only).
        shard: ``(i, n)``: only every n-th of those frames from the i-th (``klane eval`` under torchrun: rank i of
            n; ``klane.eval.evaluate.aggregate`` puts the shards' per-frame scores back together).

    Raises:
        ValueError: no frame to predict (named split, root), a batch size or worker count out of range.
        FileExistsError: a prediction file exists and ``overwrite`` is False.
    """
    check_field("eval.batch_size", batch_size, "--batch-size")
    check_field("data.workers", workers, "--workers")
    records, skipped = split_frames(predictor, index, split, score, max_frames, shard)
    out = Path(out_dir) if out_dir is not None else None
    if out is not None:  # refuse existing predictions and an unwritable folder before any work
        check_output_folder(out, [f"{r.ts}.npz" for r in records], overwrite=overwrite)
        out.mkdir(parents=True, exist_ok=True)
    items, seconds, predicted = [], 0.0, []
    bar = tqdm(total=len(records), unit="frame", desc=predictor.name, dynamic_ncols=True) if progress else None
    try:
        for positions, preds, spent in predictor.feed(predictor, records, batch_size, workers, warmup):
            for i, pred in zip(positions, preds):
                record = records[i]
                if out is not None:
                    write_prediction(out / f"{record.ts}.npz", pred["conf"], pred["cls"], pred.get("cls_logits"))
                predicted.append(record.ts)
                if score:
                    items.append((record, read_label(record.paths["label"]), pred))
            seconds += spent
            if bar is not None:
                bar.update(len(positions))
    finally:
        if bar is not None:
            bar.close()
    result = score_frames(items, lanes=True) if score else None  # the lane figures too (metrics.json "lanes")
    return SplitRun(predicted, skipped, seconds, result)


@dataclass
class EvalReport:
    """What ``report_split`` measured: the benchmark result, its JSON (benchmark schema + fps, gflops), the table."""

    result: EvalResult
    metrics: dict
    table: str
    fps: float | None
    gflops: float | None
    frames: int
    pred_dir: Path | None = None
    extra: dict = field(default_factory=dict)


def eval_table(result: EvalResult, name: str) -> str:
    """The table ``klane eval`` prints and writes: Table 1's per-condition F1, then the lanes in metres."""
    table = render_table(result, name=name)
    if result.lanes is not None:
        table += "\n\nLanes in metres (docs/benchmark.md):\n" + render_lanes_table(result.lanes, name=name)
    return table


def report_split(
    predictor: Predictor,
    index: DatasetIndex | str | os.PathLike,
    split: str = "test",
    out_dir: str | os.PathLike | None = None,
    *,
    batch_size: int = 1,
    workers: int = 0,
    warmup: int = 0,
    max_frames: int | None = None,
    progress: bool = False,
    gflops: float | None = None,
) -> EvalReport:
    """``run_split`` scoring the labelled frames of ``split``, as the report of ``klane eval``: the result with its
    FPS, its JSON (plus ``fps`` and ``gflops``, given by the caller for a network) and the table."""
    if not isinstance(index, DatasetIndex):
        index = DatasetIndex(index)
    run = run_split(
        predictor,
        index,
        split,
        out_dir,
        batch_size=batch_size,
        workers=workers,
        warmup=warmup,
        max_frames=max_frames,
        progress=progress,
    )
    result = run.result
    if run.fps is not None and math.isfinite(run.fps):
        result.fps = round(run.fps, 3)
    data = dict(result.to_json())
    data["fps"] = result.fps
    data["gflops"] = None if gflops is None else round(gflops, 3)
    table = eval_table(result, predictor.name)
    return EvalReport(result, data, table, run.fps, gflops, len(run.predicted), Path(out_dir) if out_dir else None)


def infer_clouds(
    predictor: Predictor,
    pcd_paths: Sequence[str | os.PathLike],
    pred_dir: str | os.PathLike | None = None,
    overwrite: bool = False,
) -> dict:
    """Predict raw point clouds. Returns the polyline file form keyed by frame (docs/benchmark.md#lane-files):
    {"format": "klane-lanes", "version": 1, "model": name, "units": "m", "frames": {"<frame>": {"pcd", "lane_cells",
    "lanes": [{"id", "points": [[x, y], ...], "score"}]}}}: one lane per connected run of a lane id, ordered along
    the lane (klane.io.lanes.prediction_runs), x, y in metres (lidar frame, x forward, y left). A frame is named
    by ``klane.io.lanes.frame_name`` (pc_<ts>.pcd -> <ts>), and so is its npz in ``pred_dir``."""
    frames = {}
    for path in map(Path, pcd_paths):
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no such point cloud")
        name = frame_name(path)
        if name in frames:
            raise InputError(f"{path}: a second cloud of frame {name} (frames are keyed by file name)")
        pred = predictor.predict(FrameRecord(seq="", ts=name, split="unlabelled", paths={"pc": path}))
        if pred_dir is not None:
            write_prediction(
                Path(pred_dir) / f"{name}.npz", pred["conf"], pred["cls"], pred.get("cls_logits"), overwrite=overwrite
            )
        frames[name] = {
            "pcd": str(path),
            "lane_cells": int(lane_cells(pred["conf"]).sum()),
            **lanes_to_json(prediction_runs(pred)),
        }
    return {
        "format": LANES_FORMAT,
        "version": LANES_FORMAT_VERSION,
        "model": predictor.name,
        "units": "m",
        "frames": frames,
    }
