"""Scoring a split: per-frame F1 of every metric, then the mean per condition (docs/benchmark.md).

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

import copy
import logging
import os
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from klane import constants as C
from klane.errors import InputError
from klane.eval.lanes import LANE_RULE, aggregate_lanes, score_frame_lanes
from klane.eval.metrics import F1_EPSILON, TOLERANCE_CELLS, frame_f1
from klane.io import read_label
from klane.io.lanes import label_lanes, prediction_lanes, read_lanes
from klane.io.prediction import CONF_THRESHOLD, as_prediction, decode, near_misses, read_prediction

log = logging.getLogger(__name__)

__all__ = [
    "BASE_METRICS",
    "BENCHMARK_RULE",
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

# The rule a result was scored with, recorded in its JSON (as nuScenes' metrics serialise their config), read from
# the places that apply it: the decode threshold (klane.io.prediction), the tolerance and F1 (klane.eval.metrics),
# the groups (klane.constants).
BENCHMARK_RULE = {
    "conf_threshold": CONF_THRESHOLD,  # a lane cell: conf > threshold, strictly
    "tolerance_cells": TOLERANCE_CELLS,  # offset metrics; their _strict variants compare cell to cell
    "offset_interior_only": True,  # offset metrics count rows and cols tolerance..143-tolerance only
    "f1_epsilon": F1_EPSILON,
    "aggregation": "mean of per-frame F1, percent",
    "condition_groups": {
        "order": list(CONDITION_GROUPS),
        "normal": {"none_of": list(C.SHAPE_CONDITIONS)},
        "occ4-6": {"any_of": list(C.POOLED_OCCLUSIONS)},
    },
}


def score_frame(label: np.ndarray, prediction: dict | None) -> dict[str, float]:
    """Per-frame F1 of every metric (fractions in [0, 1]); ``prediction`` None scores 0 everywhere.

    Args:
        label: (144, 150) or (144, 144) uint8 label (label orientation).
        prediction: a klane.io.prediction.Prediction, or a mapping {"conf": (144, 144) probability, "cls":
            (144, 144) ids[, "cls_logits": (7, 144, 144)]}; a Prediction whose ``cls_from_logits`` is set has its
            logits' class ids in ``cls`` (not decoded again).
    """
    if prediction is None:
        return dict.fromkeys(BASE_METRICS, 0.0)
    label = np.asarray(label)
    grid = label[:, : C.GRID_COLS]
    conf_label = (grid != C.BACKGROUND).astype(np.uint8)
    prediction = as_prediction(prediction)
    maps = decode(prediction.conf, prediction.cls_logits, prediction.logit_ids())
    cls_pred = np.asarray(prediction.cls)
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
    """Scores of a split. ``total`` and ``conditions`` are in percent; ``per_frame`` holds fractions; ``rule`` is the
    benchmark rule they were scored with (BENCHMARK_RULE; None when read from a file that did not record it)."""

    frames: int
    total: dict[str, float]
    conditions: dict[str, dict[str, float]]
    per_frame: dict[str, dict[str, float]] = field(default_factory=dict)
    frame_conditions: dict[str, tuple[str, ...]] = field(default_factory=dict)
    missing: list[str] = field(default_factory=list)
    fps: float | None = None
    rule: dict | None = field(default_factory=lambda: copy.deepcopy(BENCHMARK_RULE))
    lanes: dict | None = None  # the lane-instance figures (klane.eval.lanes.aggregate_lanes) when scored
    # each frame's lane figures (klane.eval.lanes.FrameLanes) behind ``lanes``: shards of a split put them together
    lane_frames: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def cells(self) -> bool:
        """Whether the per-cell metrics were scored (not for polyline predictions)."""
        return bool(self.total)

    def to_json(self) -> dict:
        """The benchmark schema {"frames", "total": {metric: %}, "conditions": {group: {metric: %}}} and the "rule"
        it was scored with (BENCHMARK_RULE).

        Metrics: conf, cls, conf_strict, cls_strict, plus conf_by_cls, conf_cls_idx, conf_by_cls_strict and
        conf_cls_idx_strict when the predictions carry class logits. ``missing`` and ``fps`` stay attributes (not in the JSON).
        "lanes" (the lane-instance figures and their rules, docs/benchmark.md#lanes-in-metres) when they were scored;
        for polyline predictions "total" and "conditions" are empty (no per-cell scores).
        """
        data = {
            "frames": self.frames,
            "total": dict(self.total),
            "conditions": {group: dict(scores) for group, scores in self.conditions.items()},
            "rule": self.rule,
        }
        if self.lanes is not None:
            data["lanes"] = copy.deepcopy(self.lanes)
        return data

    @classmethod
    def from_json(cls, data: dict, where: str = "metrics.json") -> EvalResult:
        """A result read back from ``to_json()`` output (``klane evaluate --json``, ``klane eval``'s metrics.json,
        whose "fps" is read too). ``rule`` is None for a file written before results recorded it; compare it with
        BENCHMARK_RULE to know whether two results were scored alike. ValueError names ``where``."""
        if not isinstance(data, dict) or not {"frames", "total", "conditions"} <= set(data):
            got = sorted(data) if isinstance(data, dict) else type(data).__name__
            raise ValueError(f"{where}: expected a result with frames, total and conditions, got {got}")

        def scores(value, what: str) -> dict[str, float]:
            ok = isinstance(value, dict) and all(
                isinstance(v, (int, float)) and not isinstance(v, bool) for v in value.values()
            )
            if not ok:
                raise ValueError(f"{where}: {what} must map metric names to numbers, got {value!r:.80}")
            return {str(k): float(v) for k, v in value.items()}

        frames, fps, rule = data["frames"], data.get("fps"), data.get("rule")
        if not isinstance(frames, int) or isinstance(frames, bool) or frames < 0:
            raise ValueError(f"{where}: frames = {frames!r}, expected a count")
        if not isinstance(data["conditions"], dict):
            raise ValueError(f"{where}: conditions must map condition groups to scores")  # noqa: TRY004 (bad file)
        unknown = [g for g in data["conditions"] if g not in CONDITION_GROUPS]
        if unknown:
            raise ValueError(f"{where}: unknown condition group(s) {unknown}; expected {', '.join(CONDITION_GROUPS)}")
        if fps is not None and (not isinstance(fps, (int, float)) or isinstance(fps, bool)):
            raise ValueError(f"{where}: fps = {fps!r}, expected a number or null")
        if rule is not None and not isinstance(rule, dict):
            raise ValueError(f"{where}: rule = {rule!r:.80}, expected an object")
        lanes = data.get("lanes")
        if lanes is not None and not (isinstance(lanes, dict) and isinstance(lanes.get("total"), dict)):
            raise ValueError(f"{where}: lanes = {lanes!r:.80}, expected an object with total")
        conditions = {g: scores(v, f"conditions[{g!r}]") for g, v in data["conditions"].items()}
        return cls(frames, scores(data["total"], "total"), conditions, fps=fps, rule=rule, lanes=lanes)


def _mean_percent(values: list[float]) -> float:
    return float(np.mean(np.asarray(values, dtype=np.float64))) * 100.0


def _aggregate(
    per_frame: dict[str, dict[str, float]], frame_conditions: dict[str, tuple[str, ...]], missing: list[str]
) -> tuple[dict, dict]:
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


def score_frames(
    items: Iterable[tuple], progress: bool = False, lanes: bool = False, station_m: float = LANE_RULE["station_m"]
) -> EvalResult:
    """Score in-memory predictions.

    Args:
        items: iterable of (record, label (144, 150) uint8, prediction dict or None). ``record`` needs ``.ts`` and
            ``.conditions`` (a klane.io.FrameRecord); None predictions score 0 and are listed as missing. A
            prediction may also be a list of lanes (klane.io.lanes.Lane: polylines in metres): then only the lane
            figures are scored (no per-cell metric), and ``lanes`` is implied.
        progress: show a tqdm bar (CLI use).
        lanes: also score the lane-instance metrics (klane.eval.lanes) into ``result.lanes``.
        station_m: the lane metrics' station spacing (LANE_RULE).
    """
    if progress:
        from tqdm import tqdm

        items = tqdm(items, desc="scoring", unit="frame")
    per_frame: dict[str, dict[str, float]] = {}
    frame_conditions: dict[str, tuple[str, ...]] = {}
    lane_frames: dict = {}
    missing: list[str] = []
    kinds = set()
    for record, label, prediction in items:
        ts = str(record.ts)
        polylines = isinstance(prediction, list)
        if prediction is not None:
            kinds.add(polylines)
            if len(kinds) > 1:
                raise ValueError(f"frame {ts}: grid and polyline predictions mixed in one evaluation")
        if not polylines:
            per_frame[ts] = score_frame(label, prediction)
        frame_conditions[ts] = tuple(getattr(record, "conditions", ()) or ())
        if lanes or polylines:
            pred_lanes = prediction if polylines else ([] if prediction is None else prediction_lanes(prediction))
            lane_frames[ts] = score_frame_lanes(label_lanes(label), pred_lanes, station_m)
        if prediction is None:
            missing.append(ts)
    if kinds == {True}:  # polylines only: no per-cell scores
        result = EvalResult(len(frame_conditions), {}, {}, {}, frame_conditions, missing)
    else:
        result = aggregate(per_frame, frame_conditions, missing)
        if not lanes:
            return result
    result.lanes = aggregate_lanes(lane_frames, frame_conditions, station_m)
    result.lane_frames = lane_frames
    return result


def aggregate(
    per_frame: dict[str, dict[str, float]],
    frame_conditions: dict[str, tuple[str, ...]],
    missing: list[str] | None = None,
) -> EvalResult:
    """The split's result from per-frame scores (``score_frame``) in frame order: what ``score_frames`` returns
    for the same frames (e.g. scores computed by several processes, put back in order)."""
    missing = list(missing or [])
    total, conditions = _aggregate(per_frame, frame_conditions, missing)
    return EvalResult(len(per_frame), total, conditions, per_frame, frame_conditions, missing)


def _missing_message(split: str, pred_dir: Path, missing: list[str], n: int, kind: str = "npz") -> str:
    shown = ", ".join(missing[:20]) + (f", ... ({len(missing) - 20} more)" if len(missing) > 20 else "")
    near = near_misses(pred_dir, missing) if kind == "npz" else {}
    hint = ""
    if near:
        ts, name = next(iter(near.items()))
        more = f" and {len(near) - 1} more like it" if len(near) > 1 else ""
        hint = (
            f"; {name!r} looks meant for {ts} but a prediction must be named {ts}.npz (the 15-digit time "
            f"string, lower-case .npz){more}"
        )
    return (
        f"{pred_dir}: {len(missing)} of {n} {split} frames have no prediction <ts>.{kind}: {shown}{hint} "
        f"(pass --allow-missing to score them 0)"
    )


def _lane_source(pred: Path) -> tuple[str, object]:
    """What a prediction path holds: ("npz", folder), ("json", folder of <ts>.json) or ("frames", {ts: lanes})."""
    if pred.is_file():
        lanes = read_lanes(pred)
        if not isinstance(lanes, dict):
            raise InputError(f'{pred}: one frame\'s lanes; a single lane file must hold {{"frames": {{"<ts>": ...}}}}')
        return "frames", lanes
    if not pred.is_dir():
        raise FileNotFoundError(f"{pred}: prediction folder not found")
    has_npz = any(pred.glob("*.npz"))
    return ("json", pred) if not has_npz and any(pred.glob("*.json")) else ("npz", pred)


def _prediction(kind: str, source, pred_dir: Path, ts: str):
    """Frame ``ts``'s prediction from what :func:`_lane_source` found (``kind``, ``source``): its lanes, its .npz
    prediction, or None where the folder has no file for it."""
    if kind == "frames":
        return source.get(ts)
    path = pred_dir / f"{ts}.{kind}"
    if not path.is_file():
        return None
    if kind == "npz":
        return read_prediction(path)
    lanes = read_lanes(path)
    if isinstance(lanes, dict):
        raise InputError(f'{path}: several frames; a <ts>.json holds one frame, {{"lanes": [...]}}')
    return lanes


def evaluate(
    index,
    pred_dir: str | os.PathLike,
    split: str = "test",
    allow_missing: bool = False,
    progress: bool = False,
    lanes: bool = False,
    station_m: float = LANE_RULE["station_m"],
) -> EvalResult:
    """Score predictions against every labelled frame of a split.

    Args:
        index: a klane.io.DatasetIndex (``.split(name)`` -> FrameRecords with ``paths["label"]``).
        pred_dir: folder of ``<ts>.npz`` prediction files (label orientation); or polyline predictions
            (docs/benchmark.md#lane-files): a folder of ``<ts>.json`` (and no .npz), or one JSON file keyed by
            frame ({"frames": {"<ts>": {"lanes": [...]}}}, what ``klane infer --out`` writes). Polylines are
            scored by the lane metrics only.
        split: "test" (labels in test/, conditions from description_frames_test.txt) or "train".
        allow_missing: score frames without a prediction 0 instead of failing.
        lanes: also score the lane-instance metrics (``result.lanes``; always for polylines).
        station_m: the lane metrics' station spacing in metres.

    Raises:
        FileNotFoundError: pred_dir missing, or frames without a prediction (unless allow_missing).
        ValueError: empty split, or a malformed prediction file (named).
    """
    pred_dir = Path(pred_dir)
    kind, source = _lane_source(pred_dir)
    records = [r for r in index.split(split) if "label" in r.paths]
    if not records:
        raise ValueError(f"{getattr(index, 'root', index)}: no labelled {split} frames to evaluate")
    if kind == "frames":
        missing = [r.ts for r in records if r.ts not in source]
    else:
        missing = [r.ts for r in records if not (pred_dir / f"{r.ts}.{kind}").is_file()]
    if missing and not allow_missing:
        raise FileNotFoundError(
            _missing_message(split, pred_dir, missing, len(records), "npz" if kind == "npz" else "json")
        )
    if missing:
        log.warning("%d of %d %s frames have no prediction; scored 0", len(missing), len(records), split)

    def items():
        for r in records:
            pred = _prediction(kind, source, pred_dir, r.ts)
            if kind != "npz" and pred is None:
                pred = []  # a polyline frame without lanes file: no lane found
            yield r, read_label(r.paths["label"]), pred

    result = score_frames(items(), progress=progress, lanes=lanes or kind != "npz", station_m=station_m)
    result.missing = missing
    return result
