"""Prediction over a split: run a network (or any Predictor) on every frame, write prediction files, score them.

torch is imported inside the functions: importing klane.eval stays torch-free.

    model, ckpt = klane.models.load_checkpoint("runs/demo/best.pt")
    report = predict(model, DatasetIndex(root), "test", "preds/")
    print(report.table)
"""

from __future__ import annotations

import logging
import math
import os
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

log = logging.getLogger(__name__)


@runtime_checkable
class Predictor(Protocol):
    """Anything that predicts frames: ``predict(batch)`` -> one prediction dict per frame (``conf`` (144, 144)
    float32 probability, ``cls`` (144, 144) uint8 ids / 255, optional ``cls_logits``), label orientation.

    ``batch`` is what ``input_kind`` asks for: "proj"/"pillars" -> the collated tensor batch of klane.data;
    "points" -> a list of point clouds (structured arrays as klane.io.read_pcd returns them).
    """

    input_kind: str

    def predict(self, batch) -> list[dict[str, np.ndarray]]: ...


class ModelPredictor:
    """A network as a Predictor (fused when it supports ``fuse()``, bf16 autocast on CUDA)."""

    def __init__(self, model, device: str | None = None, fuse: bool = True, amp: bool = True):
        import torch

        from klane.train.modeling import input_kind

        self.device = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
        model = model.eval()
        self.input_kind = input_kind(model)
        if fuse and hasattr(model, "fuse"):
            model = model.fuse()
        if self.device.type == "cuda":
            try:
                from klane.models import prepare_for_inference

                model = prepare_for_inference(model)
            except ImportError:
                pass
        self.model = model.to(self.device).eval()
        self.amp = amp and self.device.type == "cuda"
        self.forward_s = 0.0
        self.frames = 0

    def _forward(self, batch):
        import torch

        from klane.train.modeling import model_inputs

        inputs = model_inputs(batch, self.device)
        with torch.no_grad(), torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.amp):
            return self.model(inputs)

    def warm_up(self, batch, iterations: int) -> None:
        for _ in range(iterations):
            self._forward(batch)
        self._sync()

    def _sync(self) -> None:
        import torch

        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)

    def predict(self, batch) -> list[dict[str, np.ndarray]]:
        from klane.train.modeling import outputs_to_predictions

        self._sync()
        start = time.perf_counter()
        out = self._forward(batch)
        self._sync()
        self.forward_s += time.perf_counter() - start
        self.frames += int(out["conf"].shape[0])
        return outputs_to_predictions(out)


class HeuristicPredictor:
    """klane.heuristic.HeuristicDetector as a Predictor over raw point clouds."""

    input_kind = "points"

    def __init__(self, **params):
        from klane.heuristic import HeuristicDetector

        self.detector = HeuristicDetector(**params)
        self.forward_s = 0.0
        self.frames = 0

    def predict(self, batch) -> list[dict[str, np.ndarray]]:
        preds = []
        for points in batch:
            start = time.perf_counter()
            det = self.detector.detect(points)
            self.forward_s += time.perf_counter() - start
            self.frames += 1
            preds.append({"conf": np.asarray(det.conf, np.float32), "cls": np.asarray(det.cls, np.uint8)})
        return preds


@dataclass
class EvalReport:
    """What ``predict`` measured: the benchmark result, its JSON (benchmark schema + fps, gflops), the table."""

    result: Any
    metrics: dict
    table: str
    fps: float | None
    gflops: float | None
    frames: int
    pred_dir: Path | None = None
    extra: dict = field(default_factory=dict)


def summary(result) -> dict[str, float]:
    """Headline numbers of an EvalResult: total conf and cls F1 in percent."""
    data = result.to_json() if hasattr(result, "to_json") else dict(result)
    total = data.get("total", data)
    if isinstance(total, dict) and "conf" in total:
        conf, cls = total["conf"], total.get("cls")
    else:
        conf, cls = data["conf_f1"], data.get("cls_f1")
    conf = conf.get("f1", conf) if isinstance(conf, dict) else conf
    cls = cls.get("f1", cls) if isinstance(cls, dict) else cls
    return {"conf_f1": float(conf), "cls_f1": float(cls) if cls is not None else float("nan")}


def _batches(dataset, batch_size: int, workers: int, points: bool) -> Iterable:
    if points:
        from klane.io import read_pcd

        for start in range(0, len(dataset.records), batch_size):
            chunk = list(range(start, min(start + batch_size, len(dataset.records))))
            yield chunk, [read_pcd(dataset.records[i].paths["pc"]) for i in chunk]
        return
    import torch
    from torch.utils.data import DataLoader

    from klane.data import collate

    loader = DataLoader(dataset, batch_size=batch_size, shuffle=False, num_workers=workers, collate_fn=collate,
                        generator=torch.Generator().manual_seed(0))
    for batch in loader:
        yield batch["index"].tolist(), batch


def _label_of(dataset, i: int) -> np.ndarray:
    from klane.io import read_label

    return np.asarray(read_label(dataset.records[i].paths["label"]), np.uint8)


def run_predictor(predictor, dataset, batch_size: int = 1, workers: int = 0, out_dir: str | os.PathLike | None = None,
                  warmup: int = 0, progress: bool = False) -> tuple[Any, dict]:
    """Predict every frame of ``dataset`` (a klane.data.LaneDataset or anything with ``records`` and the same
    items), optionally write ``out_dir/<ts>.npz``, and score with klane.metrics.score_frames.

    Returns:
        (EvalResult, {"frames", "forward_s", "fps"}).
    """
    from klane import metrics

    points = getattr(predictor, "input_kind", "") == "points"
    items, warmed = [], False
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(dataset.records), unit="frame", desc="eval", dynamic_ncols=True)
    for indices, batch in _batches(dataset, batch_size, workers, points):
        if warmup and not warmed and hasattr(predictor, "warm_up"):
            predictor.warm_up(batch, warmup)
            warmed = True
        preds = predictor.predict(batch)
        labels = batch["label"].numpy() if isinstance(batch, dict) else [_label_of(dataset, i) for i in indices]
        for i, pred, label in zip(indices, preds, labels):
            record = dataset.records[i]
            if out_dir is not None:
                metrics.write_prediction(Path(out_dir) / f"{record.ts}.npz", pred["conf"], pred["cls"],
                                         pred.get("cls_logits"))
            items.append((record, np.asarray(label, np.uint8), pred))
        if bar is not None:
            bar.update(len(indices))
    if bar is not None:
        bar.close()
    frames = getattr(predictor, "frames", len(items))
    forward_s = getattr(predictor, "forward_s", 0.0)
    fps = frames / forward_s if forward_s > 0 else None
    return metrics.score_frames(items), {"frames": len(items), "forward_s": forward_s, "fps": fps}


def score_dataset(model, dataset, device, batch_size: int = 1, workers: int = 0, amp: bool = True) -> tuple[Any, dict]:
    """Validation during training: the unfused model, no files written."""
    predictor = ModelPredictor(model, device=str(device), fuse=False, amp=amp)
    was_training = model.training
    try:
        return run_predictor(predictor, dataset, batch_size, workers)
    finally:
        model.train(was_training)


def count_gflops(model, kind: str) -> float | None:
    """GFLOPs of one frame (torch.utils.flop_counter, 2 FLOPs per multiply-add) on a zero input of full size."""
    import torch
    from torch.utils.flop_counter import FlopCounterMode

    from klane.constants import NUM_PILLARS, PILLAR_FEATURES, POINTS_PER_PILLAR, PROJ_SIZE

    device = next(model.parameters()).device
    if kind == "proj":
        batch = {"proj": torch.zeros(1, 3, PROJ_SIZE, PROJ_SIZE, device=device)}
    elif kind == "pillars":
        idx = torch.arange(NUM_PILLARS, device=device)
        indices = torch.stack([torch.zeros_like(idx), idx // 144, idx % 144], dim=1)[None]
        batch = {"pillars": torch.zeros(1, NUM_PILLARS, POINTS_PER_PILLAR, PILLAR_FEATURES, device=device),
                 "pillar_indices": indices}
    else:
        return None
    try:
        with torch.no_grad(), FlopCounterMode(display=False) as counter:
            model(batch)
        return counter.get_total_flops() / 1e9
    except Exception as exc:  # noqa: BLE001 - GFLOPs are informative; never fail an evaluation over them
        log.warning("could not count GFLOPs: %s", exc)
        return None


def predict(model_or_predictor, index, split: str = "test", out_dir: str | os.PathLike | None = None,
            batch_size: int = 1, device: str | None = None, workers: int = 0, cache_dir: str | None = None,
            warmup: int = 3, fuse: bool = True, progress: bool = False, max_frames: int | None = None,
            compact_pillars: bool = False) -> EvalReport:
    """Run a model (or a Predictor) over ``split`` of ``index`` (a klane.io.DatasetIndex or a root path), write one
    prediction npz per frame into ``out_dir`` (if given), and score it.

    FPS counts only the network's forward (after ``warmup`` iterations, with CUDA synchronisation).
    ``compact_pillars`` feeds pillar models only their non-empty pillars (identical outputs, faster; FPS is then
    not comparable with full-tensor numbers).
    """
    from klane import metrics

    root = getattr(index, "root", index)
    if isinstance(model_or_predictor, Predictor) and hasattr(model_or_predictor, "predict"):
        predictor, gflops = model_or_predictor, None
    else:
        predictor = ModelPredictor(model_or_predictor, device=device, fuse=fuse)
        gflops = count_gflops(predictor.model, predictor.input_kind)
    kind = predictor.input_kind if predictor.input_kind in ("proj", "pillars") else "proj"
    from klane.data import LaneDataset

    dataset = LaneDataset(root, split, kind, cache_dir=cache_dir, max_frames=max_frames,
                          compact_pillars=compact_pillars)
    if out_dir is not None:
        Path(out_dir).mkdir(parents=True, exist_ok=True)
    result, timing = run_predictor(predictor, dataset, batch_size, workers, out_dir, warmup, progress)
    fps = timing["fps"]
    if fps is not None and math.isfinite(fps):
        result.fps = round(fps, 3)
    data = dict(result.to_json())
    data["fps"] = result.fps
    data["gflops"] = None if gflops is None else round(gflops, 3)
    if isinstance(predictor, HeuristicPredictor):
        row_name = "heuristic"
    else:
        row_name = getattr(getattr(predictor, "model", None), "name", None) or "ours"
    table = metrics.render_table(result, name=row_name)
    return EvalReport(result, data, table, fps, gflops, timing["frames"], Path(out_dir) if out_dir else None)


def lanes_of(prediction: dict[str, np.ndarray]) -> dict[int, np.ndarray]:
    """Lanes of one prediction as polylines: {lane id: (N, 2) x, y in metres, ordered by x}, taken from the
    predicted id grid where the confidence is above 0.5 (the benchmark's conf_cls_idx)."""
    from klane import labels

    grid = np.asarray(prediction["cls"], np.uint8).copy()
    grid[np.asarray(prediction["conf"]) <= 0.5] = 255
    return labels.label_to_polylines(labels.label_from_grid(grid))


def infer_clouds(model, pcd_paths: list, device: str | None = None, pred_dir: str | os.PathLike | None = None,
                 fuse: bool = True) -> dict:
    """Predict raw point clouds. Returns {"model": name, "frames": [{"pcd", "lanes": {id: [[x, y], ...]},
    "num_lanes", "lane_cells"}]} with x, y in metres (lidar frame, x forward, y left)."""
    from klane import bev, metrics
    from klane.data import collate
    from klane.io import read_pcd

    predictor = ModelPredictor(model, device=device, fuse=fuse)
    frames = []
    for path in pcd_paths:
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no such point cloud")
        points = read_pcd(path)
        if predictor.input_kind == "proj":
            item = {"proj": bev.project(points)}
        else:
            pillars, indices = bev.pillarize(points)
            item = {"pillars": pillars, "pillar_indices": indices}
        pred = predictor.predict(collate([item]))[0]
        if pred_dir is not None:
            metrics.write_prediction(Path(pred_dir) / f"{path.stem}.npz", pred["conf"], pred["cls"],
                                     pred.get("cls_logits"))
        lanes = lanes_of(pred)
        frames.append({
            "pcd": str(path),
            "num_lanes": len(lanes),
            "lane_cells": int(((pred["conf"] > 0.5)).sum()),
            "lanes": {str(k): np.round(v, 3).tolist() for k, v in sorted(lanes.items())},
        })
    return {"model": getattr(model, "name", type(model).__name__), "units": "m", "frames": frames}
