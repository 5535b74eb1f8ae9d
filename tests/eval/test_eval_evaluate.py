"""Split evaluation: aggregation per condition, missing predictions, JSON schema, Table 1 and the CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import klane.commands.evaluate
import klane.io
from klane import labels as L
from klane import metrics as M
from klane.cli import main
from klane.eval.evaluate import condition_groups
from klane.io import FrameRecord as _Record


class _FakeIndex:
    """The slice of klane.io.DatasetIndex that evaluate() uses."""

    def __init__(self, root: Path, records: list[_Record]):
        self.root = root
        self.frames = records

    def split(self, name: str):
        return [r for r in self.frames if r.split == name]


def _label(col: int) -> np.ndarray:
    """A label with lane 2 straight down grid column ``col`` (rows 0..143)."""
    grid = np.full((144, 144), 255, np.uint8)
    grid[:, col] = 2
    return L.label_from_grid(grid)


def _prediction(label: np.ndarray, shift: int) -> dict:
    grid = np.roll(L.grid_of(label), shift, axis=1)
    return {"conf": (grid != 255).astype(np.float32) * 0.9, "cls": grid.copy()}


CONDS = {
    "000001000000001": ("daylight", "urban", "occ0"),
    "000001000000002": ("night", "highway", "curve", "occ5"),
    "000001000000003": ("daylight", "highway", "merging", "lightcurve", "occ4"),
}


@pytest.fixture
def tree(tmp_path):
    records = []
    for k, (ts, conds) in enumerate(CONDS.items()):
        path = klane.io.write_label(tmp_path / "test" / f"bev_tensor_label_{ts}.pickle", _label(40 + k))
        records.append(_Record("seq_1", ts, "test", conds, 2, {"label": path}))
    index = _FakeIndex(tmp_path, records)
    pred_dir = tmp_path / "pred"
    # Frame 1 exact, frame 2 shifted by 1 cell (tolerated with offset), frame 3 shifted by 2 (all wrong).
    for (ts, _), shift in zip(CONDS.items(), (0, 1, 2)):
        label = klane.io.read_label(tmp_path / "test" / f"bev_tensor_label_{ts}.pickle")
        p = _prediction(label, shift)
        M.write_prediction(pred_dir / f"{ts}.npz", p["conf"], p["cls"])
    return index, pred_dir


def test_condition_groups():
    assert condition_groups(("daylight", "urban", "occ0")) == ["daylight", "urban", "normal", "occ0"]
    assert condition_groups(("night", "curve", "occ6")) == ["night", "curve", "occ6", "occ4-6"]
    assert condition_groups(()) == []


def test_evaluate_aggregates_means_per_condition(tree):
    index, pred_dir = tree
    result = M.evaluate(index, pred_dir)
    f1 = {ts: s["conf"] for ts, s in result.per_frame.items()}
    # Interior rows 1..142 hold 142 label cells: exact/one-cell shift -> F1 1 (up to 1e-16), two-cell shift -> 0.
    assert f1["000001000000001"] == pytest.approx(1.0) and f1["000001000000002"] == pytest.approx(1.0)
    assert f1["000001000000003"] == 0.0
    # Strict: only the exact frame scores.
    assert result.per_frame["000001000000002"]["conf_strict"] == 0.0
    out = result.to_json()
    assert out["frames"] == 3
    assert set(out["total"]) == {"conf", "cls", "conf_strict", "cls_strict"}
    assert out["total"]["conf"] == pytest.approx(200 / 3)
    assert out["total"]["conf_strict"] == pytest.approx(100 / 3)
    c = out["conditions"]
    assert set(c) == {
        "daylight",
        "night",
        "urban",
        "highway",
        "normal",
        "lightcurve",
        "curve",
        "merging",
        "occ0",
        "occ4",
        "occ5",
        "occ4-6",
    }
    assert c["daylight"]["conf"] == pytest.approx(50.0)
    # cls FPs have no tolerance: the shifted frame has 142 TP and 142 FP -> F1 2/3.
    assert c["night"]["cls"] == pytest.approx(200 / 3)
    assert c["normal"]["conf"] == pytest.approx(100.0)
    assert c["occ4-6"]["conf"] == pytest.approx(50.0)
    assert c["merging"]["conf"] == 0.0
    table = M.render_table(result, digits=1)
    lines = table.splitlines()
    assert lines[0].startswith("| model | Total | Day | Night | Urban | Highway | Normal | Gentle curve |")
    assert "| ours | 66.7/55.6 | 50.0/50.0 | 100.0/66.7 | 100.0/100.0 |" in lines[2]
    assert "Occ1 |" in lines[0] and lines[2].count(" - ") == 3  # occ1, occ2, occ3 empty
    assert "FPS" in M.render_table(result, fps=12.5)


def test_missing_predictions(tree):
    index, pred_dir = tree
    (pred_dir / "000001000000002.npz").unlink()
    with pytest.raises(FileNotFoundError, match="1 of 3 test frames have no prediction <ts>.npz: 000001000000002"):
        M.evaluate(index, pred_dir)
    result = M.evaluate(index, pred_dir, allow_missing=True)
    assert result.missing == ["000001000000002"]
    assert result.to_json()["total"]["conf"] == pytest.approx(100 / 3)


def test_bad_prediction_names_file(tree):
    index, pred_dir = tree
    np.savez(pred_dir / "000001000000001.npz", conf=np.zeros((144, 144), np.int64), cls=np.zeros((144, 144), np.uint8))
    with pytest.raises(ValueError, match="000001000000001.npz: conf is int64"):
        M.evaluate(index, pred_dir)


def test_logit_metrics_present_only_with_logits(tree, tmp_path):
    index, pred_dir = tree
    for r in index.frames:
        label = klane.io.read_label(r.paths["label"])
        p = _prediction(label, 0)
        logits = np.zeros((7, 144, 144), np.float32)
        logits[6] = 1
        logits[2][L.grid_of(label) == 2] = 3
        M.write_prediction(pred_dir / f"{r.ts}.npz", p["conf"], p["cls"], logits)
    out = M.evaluate(index, pred_dir).to_json()
    assert out["total"]["conf_by_cls"] == pytest.approx(100.0)
    assert out["total"]["conf_cls_idx"] == pytest.approx(100.0)
    assert "conf_by_cls" in out["conditions"]["night"]


def test_score_frames_in_memory(tree):
    index, _ = tree
    items = []
    for r in index.frames:
        label = klane.io.read_label(r.paths["label"])
        items.append((r, label, _prediction(label, 0)))
    result = M.score_frames(items)
    assert result.total["conf"] == pytest.approx(100.0) and result.total["cls_strict"] == pytest.approx(100.0)
    assert result.frames == 3


def test_cli_evaluate(tree, tmp_path, monkeypatch, capsys):
    index, pred_dir = tree
    monkeypatch.setattr(klane.commands.evaluate, "DatasetIndex", lambda root: index)
    out_json = tmp_path / "metrics.json"
    rc = main(["evaluate", "--data-root", str(tmp_path), "--pred-dir", str(pred_dir), "--json", str(out_json)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "3 test frames" in text and f"| {pred_dir.name} | 66.7/55.6 |" in text  # the row: the folder's name
    data = json.loads(out_json.read_text())
    assert data["frames"] == 3 and data["conditions"]["curve"]["conf"] == pytest.approx(100.0)
    (pred_dir / "000001000000003.npz").unlink()
    assert main(["evaluate", "--data-root", str(tmp_path), "--pred-dir", str(pred_dir)]) == 2
    assert "000001000000003" in capsys.readouterr().err


def test_result_records_its_rule_and_reads_back(tree, tmp_path, monkeypatch):
    """klane evaluate --json writes the scores and the rule they were scored with; EvalResult.from_json reads the file
    back to the same result, a file without a rule (klane before it recorded one) reads with rule None, and a
    malformed one is refused naming it."""
    from klane.eval.evaluate import BENCHMARK_RULE, EvalResult
    from klane.eval.metrics import F1_EPSILON, TOLERANCE_CELLS
    from klane.io.prediction import CONF_THRESHOLD

    index, pred_dir = tree
    monkeypatch.setattr(klane.commands.evaluate, "DatasetIndex", lambda root: index)
    out_json = tmp_path / "metrics.json"
    assert main(["evaluate", "--data-root", str(tmp_path), "--pred-dir", str(pred_dir), "--json", str(out_json)]) == 0
    data = json.loads(out_json.read_text())
    rule = data["rule"]
    assert rule == BENCHMARK_RULE
    assert (rule["conf_threshold"], rule["tolerance_cells"], rule["f1_epsilon"]) == (0.5, 1, 1e-16)
    assert (rule["conf_threshold"], rule["tolerance_cells"], rule["f1_epsilon"]) == (
        CONF_THRESHOLD,
        TOLERANCE_CELLS,
        F1_EPSILON,
    )
    assert rule["condition_groups"]["normal"] == {"none_of": ["lightcurve", "curve", "merging"]}
    assert rule["condition_groups"]["occ4-6"] == {"any_of": ["occ4", "occ5", "occ6"]}
    back = EvalResult.from_json(data, str(out_json))
    direct = M.evaluate(index, pred_dir)
    assert (back.frames, back.total, back.conditions, back.rule) == (
        direct.frames,
        direct.total,
        direct.conditions,
        direct.rule,
    )
    assert back.to_json() == data
    old = {k: v for k, v in data.items() if k != "rule"} | {"fps": 12.5, "gflops": 3.0}  # a klane eval metrics.json
    assert EvalResult.from_json(old).rule is None and EvalResult.from_json(old).fps == 12.5
    with pytest.raises(ValueError, match="metrics.json: unknown condition group"):
        EvalResult.from_json({**data, "conditions": {"sunny": {"conf": 1.0}}}, str(out_json))
    with pytest.raises(ValueError, match="m.json: total must map metric names to numbers"):
        EvalResult.from_json({**data, "total": {"conf": "high"}}, "m.json")
    with pytest.raises(ValueError, match="expected a result with frames, total and conditions"):
        EvalResult.from_json([1, 2])


def test_cli_evaluate_on_a_real_layout(tmp_path, capsys):
    """The real DatasetIndex over a tiny K-Lane tree: test labels in test/, conditions from the description file."""
    root = tmp_path / "KLane"
    lines = []
    for k, (ts, conds) in enumerate(CONDS.items()):
        paths = klane.io.frame_paths(root, "seq_1", ts, "test")
        klane.io.write_label(paths["label"], _label(50 + k))
        lines.append(f"{ts},2," + ",".join(f" {c}" for c in conds))
    train_label = klane.io.frame_paths(root, "seq_1", "000002000000000", "train")["label"]
    klane.io.write_label(train_label, _label(60))
    (root / "description_frames_test.txt").write_text("\n".join(lines) + "\n")
    pred_dir = tmp_path / "pred"
    for (ts, _), shift in zip(CONDS.items(), (0, 1, 2)):
        p = _prediction(_label(50 + list(CONDS).index(ts)), shift)
        M.write_prediction(pred_dir / f"{ts}.npz", p["conf"], p["cls"])
    out_json = tmp_path / "m.json"
    assert main(["evaluate", "--data-root", str(root), "--pred-dir", str(pred_dir), "--json", str(out_json)]) == 0
    assert "| pred | 66.7/55.6 | 50.0/50.0 | 100.0/66.7 |" in capsys.readouterr().out  # named after --pred-dir
    data = json.loads(out_json.read_text())
    assert data["frames"] == 3 and data["conditions"]["occ4-6"]["conf"] == pytest.approx(50.0)
    # The train split holds the one train label; its prediction is missing.
    assert main(["evaluate", "--data-root", str(root), "--pred-dir", str(pred_dir), "--split", "train"]) == 2
    assert "000002000000000" in capsys.readouterr().err


@pytest.mark.parametrize(
    "misnamed", ["000001000000002.NPZ", "1000000002.npz", "1.000000002.npz", "000001_000000002.npz"]
)
def test_a_misnamed_prediction_is_named_as_the_near_miss(tree, misnamed):
    index, pred_dir = tree
    (pred_dir / "000001000000002.npz").rename(pred_dir / misnamed)
    with pytest.raises(FileNotFoundError, match="no prediction") as err:
        M.evaluate(index, pred_dir)
    assert f"'{misnamed}' looks meant for 000001000000002 but a prediction must be named 000001000000002.npz" in str(
        err.value
    )


def test_the_tables_legend_says_which_words_each_column_counts():
    from klane.eval.tables import COLUMN_LEGEND

    assert "Gentle curve: lightcurve (radius > 160 m)" in COLUMN_LEGEND
    assert "Sharp curve: curve (radius < 160 m)" in COLUMN_LEGEND
    assert "Normal: none of lightcurve, curve, merging" in COLUMN_LEGEND
    assert "Occ4-6: occ4, occ5 or occ6" in COLUMN_LEGEND
