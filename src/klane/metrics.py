"""Public benchmark API: per-frame counts and F1, split evaluation and the Table 1 renderer (klane.eval), lanes in
metres (klane.eval.lanes: the lane-instance rules and figures), decoding and prediction files (klane.io.prediction).
No torch."""

from klane.eval.evaluate import EvalResult, condition_groups, evaluate, score_frame, score_frames
from klane.eval.lanes import LANE_RULES, aggregate_lanes, chamfer_distance, match_lanes, score_frame_lanes
from klane.eval.metrics import f1_from_counts, frame_counts, frame_f1
from klane.eval.tables import render_csv, render_lanes_table, render_table
from klane.io.prediction import decode, read_prediction, write_prediction

__all__ = [
    "LANE_RULES",
    "EvalResult",
    "aggregate_lanes",
    "chamfer_distance",
    "condition_groups",
    "decode",
    "evaluate",
    "f1_from_counts",
    "frame_counts",
    "frame_f1",
    "match_lanes",
    "read_prediction",
    "render_csv",
    "render_lanes_table",
    "render_table",
    "score_frame",
    "score_frame_lanes",
    "score_frames",
    "write_prediction",
]
