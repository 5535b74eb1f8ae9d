"""The published strict ("without offset") variants of the class-derived scores, conf_by_cls_strict and
conf_cls_idx_strict (the published runner's validate() computes calc_measures(..., is_wo_offset=True) of
conf_by_cls and conf_cls_idx): on hand-made predictions whose counts are worked out below."""

from __future__ import annotations

import json

import numpy as np
import pytest

import klane.commands.evaluate
import klane.io
from klane import labels as L
from klane import metrics as M
from klane.cli import main
from klane.io import FrameRecord

COL = 10  # the label's lane 2 runs straight down grid column 10, rows 0..143 (144 cells)


def _label() -> np.ndarray:
    grid = np.full((144, 144), 255, np.uint8)
    grid[:, COL] = 2
    return L.label_from_grid(grid)


def _hand_made() -> dict:
    """A prediction whose strict counts are known:

    class argmax (cls_idx) is a lane at column 10 for rows 0..71 and at column 11 for rows 72..143 (background
    elsewhere); ids are 2, except rows 36..47 of column 10, which say lane 3. conf > 0.5 on those 144 cells except
    rows 0..35 (conf 0.2).

    conf_by_cls strict (cls_idx != 255 vs the label, exact cells): TP 72 (rows 0..71), FN 72, FP 72 -> 144/288 = 0.5.
    conf_cls_idx strict (cls_idx where conf > 0.5): cells rows 36..71 of col 10 and 72..143 of col 11; exact id
    matches rows 48..71 -> TP 24, FN 144 - 24 = 120, FP 72 (col 11, label 255) -> 48 / (48 + 72 + 120) = 0.2.
    With offset, col 11 is within a cell of the lane: conf_by_cls 1.0; conf_cls_idx TP: interior label rows
    47..142 (row 47 sees the id 2 at row 48) = 96 of 142, FN 46, FP 71 (interior rows 72..142 of col 11)
    -> 192 / (192 + 71 + 46).
    """
    rows = np.arange(144)
    cols = np.where(rows < 72, COL, COL + 1)
    ids = np.where((rows >= 36) & (rows < 48), 3, 2)
    logits = np.zeros((7, 144, 144), np.float32)
    logits[6] = 1.0
    logits[ids, rows, cols] = 5.0
    conf = np.zeros((144, 144), np.float32)
    conf[rows, cols] = np.where(rows < 36, 0.2, 0.9)
    cls = np.full((144, 144), 255, np.uint8)
    cls[rows, cols] = ids
    return {"conf": conf, "cls": cls, "cls_logits": logits}


def _perfect() -> dict:
    grid = L.grid_of(_label())
    logits = np.zeros((7, 144, 144), np.float32)
    logits[6] = 1.0
    logits[2][grid == 2] = 5.0
    return {"conf": (grid != 255).astype(np.float32) * 0.9, "cls": grid.copy(), "cls_logits": logits}


def test_frame_strict_class_scores_by_hand():
    scores = M.score_frame(_label(), _hand_made())
    assert scores["conf_by_cls_strict"] == pytest.approx(0.5)
    assert scores["conf_cls_idx_strict"] == pytest.approx(0.2)
    assert scores["conf_by_cls"] == pytest.approx(1.0)
    assert scores["conf_cls_idx"] == pytest.approx(192 / (192 + 71 + 46))
    perfect = M.score_frame(_label(), _perfect())
    assert perfect["conf_by_cls_strict"] == pytest.approx(1.0) and perfect["conf_cls_idx_strict"] == pytest.approx(1.0)


def test_no_strict_class_scores_without_logits():
    p = _hand_made()
    del p["cls_logits"]
    assert not {"conf_by_cls_strict", "conf_cls_idx_strict"} & set(M.score_frame(_label(), p))


class _Index:
    def __init__(self, root, records):
        self.root, self.frames = root, records

    def split(self, name):
        return [r for r in self.frames if r.split == name]


@pytest.fixture
def tree(tmp_path):
    records = []
    pred_dir = tmp_path / "pred"
    for ts, conds, pred in (
        ("000001000000001", ("night", "urban", "occ0"), _hand_made()),
        ("000001000000002", ("daylight", "urban", "occ0"), _perfect()),
    ):
        path = klane.io.write_label(tmp_path / "test" / f"bev_tensor_label_{ts}.pickle", _label())
        records.append(FrameRecord("seq_1", ts, "test", conds, 1, {"label": path}))
        M.write_prediction(pred_dir / f"{ts}.npz", pred["conf"], pred["cls"], pred["cls_logits"])
    return _Index(tmp_path, records), pred_dir


def test_strict_class_scores_in_total_and_per_condition(tree):
    index, pred_dir = tree
    out = M.evaluate(index, pred_dir).to_json()
    assert out["total"]["conf_by_cls_strict"] == pytest.approx(75.0)  # mean of 0.5 and 1.0
    assert out["total"]["conf_cls_idx_strict"] == pytest.approx(60.0)  # mean of 0.2 and 1.0
    assert out["conditions"]["night"]["conf_by_cls_strict"] == pytest.approx(50.0)
    assert out["conditions"]["night"]["conf_cls_idx_strict"] == pytest.approx(20.0)
    assert out["conditions"]["daylight"]["conf_cls_idx_strict"] == pytest.approx(100.0)
    assert out["conditions"]["urban"]["conf_by_cls_strict"] == pytest.approx(75.0)


def test_cli_table_and_json_show_strict_class_scores(tree, tmp_path, monkeypatch, capsys):
    index, pred_dir = tree
    monkeypatch.setattr(klane.commands.evaluate, "DatasetIndex", lambda root: index)
    out_json = tmp_path / "scores.json"
    assert main(["evaluate", "--data-root", str(tmp_path), "--pred-dir", str(pred_dir), "--json", str(out_json)]) == 0
    text = capsys.readouterr().out
    # Total, Day, Night columns of the class-derived rows: conf_by_cls/conf_cls_idx, then their strict variants.
    by_cls = 100 * (1 + 192 / (192 + 71 + 46)) / 2
    assert f"| {pred_dir.name} (by cls) | 100.0/{by_cls:.1f} | 100.0/100.0 | 100.0/{100 * 192 / 309:.1f} |" in text
    assert f"| {pred_dir.name} (by cls, strict) | 75.0/60.0 | 100.0/100.0 | 50.0/20.0 |" in text
    data = json.loads(out_json.read_text())
    assert data["total"]["conf_cls_idx_strict"] == pytest.approx(60.0)
    assert data["conditions"]["night"]["conf_by_cls_strict"] == pytest.approx(50.0)
