"""Public benchmark API (implemented in klane.eval): per-frame counts and F1, decoding, prediction files,
split evaluation and the Table 1 renderer. No torch."""

from klane.eval.evaluate import EvalResult, condition_groups, evaluate, score_frame, score_frames
from klane.eval.metrics import decode, f1_from_counts, frame_counts, frame_f1, read_prediction, write_prediction
from klane.eval.tables import render_csv, render_table

__all__ = [
    "EvalResult", "condition_groups", "decode", "evaluate", "f1_from_counts", "frame_counts", "frame_f1",
    "read_prediction", "render_csv", "render_table", "score_frame", "score_frames", "write_prediction",
]
