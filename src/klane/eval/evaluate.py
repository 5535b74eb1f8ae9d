"""Scoring a split: per-frame F1 of every metric, then the mean per condition (benchmark.md "Aggregation").

1. Every frame of the split is scored on its own (``score_frame``): conf and cls with offset (the paper's pair),
   their strict variants and, when the prediction carries class logits, conf_by_cls and conf_cls_idx.
2. A group's score is the MEAN of its frames' F1 (not F1 of pooled counts), in percent.
3. Groups: all frames ("total") and each condition word of the test descriptions; "normal" = frames with none of
   lightcurve/curve/merging, "occ4-6" pools occ4, occ5 and occ6. A group with no frame is absent.

For a prediction file with ``cls_logits``, "cls" is still scored from the file's ``cls`` map; the logits give
``cls_idx`` for conf_by_cls (cls_idx != 255) and conf_cls_idx (cls_idx where conf > 0.5), with offset, and their
strict variants conf_by_cls_strict and conf_cls_idx_strict (every cell, exact), as the published validation reports.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from klane import constants as C
from klane.eval.metrics import frame_f1
from klane.io import read_label
from klane.io.prediction import decode, read_prediction

log = logging.getLogger(__name__)

__all__ = [
    "BASE_METRICS",
    "CONDITION_GROUPS",
    "LOGIT_METRICS",
    "EvalResult",
    "aggregate",
    "condition_groups",
    "evaluate",
    "score_frame",
    "score_frames",
]

BASE_METRICS = ("conf", "cls", "conf_strict", "cls_strict")
# The class-derived scores (published: conf_by_cls and cls_w_conf) and their strict variants, as the published
# validation computes them (calc_measures with and without offset).
LOGIT_METRICS = ("conf_by_cls", "conf_cls_idx", "conf_by_cls_strict", "conf_cls_idx_strict")
CONDITION_GROUPS = C.CONDITION_GROUPS  # the groups' JSON order (klane.constants)
condition_groups = C.condition_groups


def score_frame(label: np.ndarray, prediction: dict | None) -> dict[str, float]:
    """Per-frame F1 of every metric (fractions in [0, 1]); ``prediction`` None scores 0 everywhere.

    Args:
        label: (144, 150) or (144, 144) uint8 label (label orientation).
        prediction: {"conf": (144, 144) probability, "cls": (144, 144) ids[, "cls_logits": (7, 144, 144)]
            [, "cls_idx": the logits' class ids when decoded already (klane.data.batches): not decoded again]}.
    """
    if prediction is None:
        return dict.fromkeys(BASE_METRICS, 0.0)
    label = np.asarray(label)
    grid = label[:, : C.GRID_COLS]
    conf_label = (grid != C.BACKGROUND).astype(np.uint8)
    maps = decode(prediction["conf"], prediction.get("cls_logits"), prediction.get("cls_idx"))
    cls_pred = np.asarray(prediction["cls"])
    scores = {
        "conf": frame_f1(conf_label, maps["conf_pred"], "conf", True),
        "cls": frame_f1(grid, cls_pred, "cls", True),
        "conf_strict": frame_f1(conf_label, maps["conf_pred"], "conf", False),
        "cls_strict": frame_f1(grid, cls_pred, "cls", False),
    }
    if "cls_idx" in maps:
        scores["conf_by_cls"] = frame_f1(conf_label, maps["conf_by_cls"], "conf", True)
        scores["conf_cls_idx"] = frame_f1(grid, maps["conf_cls_idx"], "cls", True)
        scores["conf_by_cls_strict"] = frame_f1(conf_label, maps["conf_by_cls"], "conf", False)
        scores["conf_cls_idx_strict"] = frame_f1(grid, maps["conf_cls_idx"], "cls", False)
    return scores


@dataclass
class EvalResult:
    """Scores of a split. ``total`` and ``conditions`` are in percent; ``per_frame`` holds fractions."""

    frames: int
    total: dict[str, float]
    conditions: dict[str, dict[str, float]]
    per_frame: dict[str, dict[str, float]] = field(default_factory=dict)
    frame_conditions: dict[str, tuple[str, ...]] = field(default_factory=dict)
    missing: list[str] = field(default_factory=list)
    fps: float | None = None

    def to_json(self) -> dict:
        """Exactly the benchmark schema: {"frames", "total": {metric: %}, "conditions": {group: {metric: %}}}.

        Metrics: conf, cls, conf_strict, cls_strict, plus conf_by_cls, conf_cls_idx, conf_by_cls_strict and
        conf_cls_idx_strict when the predictions carry class logits. ``missing`` and ``fps`` stay attributes (not in the JSON).
        """
        return {
            "frames": self.frames,
            "total": dict(self.total),
            "conditions": {group: dict(scores) for group, scores in self.conditions.items()},
        }


def _mean_percent(values: list[float]) -> float:
    return float(np.mean(np.asarray(values, dtype=np.float64))) * 100.0


def _aggregate(per_frame: dict[str, dict[str, float]], frame_conditions: dict[str, tuple[str, ...]],
               missing: list[str]) -> tuple[dict, dict]:
    scored = [ts for ts in per_frame if ts not in set(missing)]
    metrics = list(BASE_METRICS)
    if scored and all(set(LOGIT_METRICS) <= per_frame[ts].keys() for ts in scored):
        metrics += LOGIT_METRICS
    members: dict[str, list[str]] = {g: [] for g in CONDITION_GROUPS}
    for ts, conds in frame_conditions.items():
        for g in condition_groups(conds):
            members[g].append(ts)

    def group(tss: list[str]) -> dict[str, float]:
        return {m: _mean_percent([per_frame[ts].get(m, 0.0) for ts in tss]) for m in metrics}

    total = group(list(per_frame)) if per_frame else dict.fromkeys(metrics, 0.0)
    conditions = {g: group(tss) for g, tss in members.items() if tss}
    return total, conditions


def score_frames(items: Iterable[tuple], progress: bool = False) -> EvalResult:
    """Score in-memory predictions.

    Args:
        items: iterable of (record, label (144, 150) uint8, prediction dict or None). ``record`` needs ``.ts`` and
            ``.conditions`` (a klane.io.FrameRecord); None predictions score 0 and are listed as missing.
        progress: show a tqdm bar (CLI use).
    """
    if progress:
        from tqdm import tqdm

        items = tqdm(items, desc="scoring", unit="frame")
    per_frame: dict[str, dict[str, float]] = {}
    frame_conditions: dict[str, tuple[str, ...]] = {}
    missing: list[str] = []
    for record, label, prediction in items:
        ts = str(record.ts)
        per_frame[ts] = score_frame(label, prediction)
        frame_conditions[ts] = tuple(getattr(record, "conditions", ()) or ())
        if prediction is None:
            missing.append(ts)
    return aggregate(per_frame, frame_conditions, missing)


def aggregate(per_frame: dict[str, dict[str, float]], frame_conditions: dict[str, tuple[str, ...]],
              missing: list[str] | None = None) -> EvalResult:  # fmt: skip
    """The split's result from per-frame scores (``score_frame``) in frame order: what ``score_frames`` returns
    for the same frames (e.g. scores computed by several processes, put back in order)."""
    missing = list(missing or [])
    total, conditions = _aggregate(per_frame, frame_conditions, missing)
    return EvalResult(len(per_frame), total, conditions, per_frame, frame_conditions, missing)


def _missing_message(split: str, pred_dir: Path, missing: list[str], n: int) -> str:
    shown = ", ".join(missing[:20]) + (f", ... ({len(missing) - 20} more)" if len(missing) > 20 else "")
    return (f"{pred_dir}: {len(missing)} of {n} {split} frames have no prediction <ts>.npz: {shown} "
            f"(pass --allow-missing to score them 0)")


def evaluate(index, pred_dir: str | os.PathLike, split: str = "test", allow_missing: bool = False,
             progress: bool = False) -> EvalResult:
    """Score ``PRED/<ts>.npz`` predictions against every labelled frame of a split.

    Args:
        index: a klane.io.DatasetIndex (``.split(name)`` -> FrameRecords with ``paths["label"]``).
        pred_dir: folder of ``<ts>.npz`` prediction files (label orientation).
        split: "test" (labels in test/, conditions from description_frames_test.txt) or "train".
        allow_missing: score frames without a prediction 0 instead of failing.

    Raises:
        FileNotFoundError: pred_dir missing, or frames without a prediction (unless allow_missing).
        ValueError: empty split, or a malformed prediction file (named).
    """
    pred_dir = Path(pred_dir)
    if not pred_dir.is_dir():
        raise FileNotFoundError(f"{pred_dir}: prediction folder not found")
    records = [r for r in index.split(split) if "label" in r.paths]
    if not records:
        raise ValueError(f"{getattr(index, 'root', index)}: no labelled {split} frames to evaluate")
    missing = [r.ts for r in records if not (pred_dir / f"{r.ts}.npz").is_file()]
    if missing and not allow_missing:
        raise FileNotFoundError(_missing_message(split, pred_dir, missing, len(records)))
    if missing:
        log.warning("%d of %d %s frames have no prediction; scored 0", len(missing), len(records), split)

    def items():
        for r in records:
            path = pred_dir / f"{r.ts}.npz"
            yield r, read_label(r.paths["label"]), (read_prediction(path) if path.is_file() else None)

    return score_frames(items(), progress=progress)
