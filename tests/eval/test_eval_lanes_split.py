"""Lanes in metres over a split: klane evaluate's lane section and JSON, per-cell scores untouched, polyline
predictions (a folder of <ts>.json or one file keyed by frame), the PR-curve PNG, and one-line errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import klane.io
from klane import labels as L
from klane import metrics as M
from klane.cli import main
from klane.eval.lanes import LANE_RULES
from klane.io.lanes import label_lanes, write_lanes

CONDS = {
    "000001000000001": ("daylight", "urban", "occ0"),
    "000001000000002": ("night", "highway", "curve", "occ5"),
    "000001000000003": ("daylight", "highway", "merging", "lightcurve", "occ4"),
}


def _label(col: int) -> np.ndarray:
    grid = np.full((144, 144), 255, np.uint8)
    grid[:, col] = 2
    grid[:, col + 22] = 3  # 3.52 m to the right
    return L.label_from_grid(grid)


@pytest.fixture
def tree(tmp_path, monkeypatch):
    """KLane/ with three test frames (a fresh folder, the working directory) and pred/: frame 1 exact, frame 2 one
    cell (0.16 m) to the right, frame 3 lane 3 missing and confidences 0.7."""
    monkeypatch.chdir(tmp_path)
    root = tmp_path / "KLane"
    lines = []
    for k, (ts, conds) in enumerate(CONDS.items()):
        klane.io.write_label(klane.io.frame_paths(root, "seq_1", ts, "test")["label"], _label(40 + k))
        lines.append(f"{ts},2," + ",".join(f" {c}" for c in conds))
    (root / "description_frames_test.txt").write_text("\n".join(lines) + "\n")
    for k, ts in enumerate(CONDS):
        grid = L.grid_of(_label(40 + k))
        if k == 1:
            grid = np.roll(grid, 1, axis=1)
        if k == 2:
            grid = np.where(grid == 3, 255, grid).astype(np.uint8)
        conf = np.where(grid != 255, 0.7 if k == 2 else 0.9, 0.0).astype(np.float32)
        M.write_prediction(tmp_path / "pred" / f"{ts}.npz", conf, grid)
    return root


@pytest.mark.slow  # scipy.optimize's first import
def test_lane_figures_beside_unchanged_per_cell_scores(tree):
    index = klane.io.DatasetIndex("KLane")
    cells = M.evaluate(index, "pred")
    both = M.evaluate(index, "pred", lanes=True)
    assert cells.lanes is None and "lanes" not in cells.to_json()
    assert (both.total, both.conditions, both.per_frame) == (cells.total, cells.conditions, cells.per_frame)
    lanes = both.to_json()["lanes"]
    assert lanes["rules"] == LANE_RULES and lanes["frames"] == 3
    total = lanes["total"]
    assert (total["gt_lanes"], total["pred_lanes"], total["matched"]) == (6, 5, 5)
    assert total["precision"] == 100.0 and total["recall"] == pytest.approx(500 / 6, abs=1e-3)
    assert total["lateral_near_m"] == pytest.approx(0.16 * 2 / 5) and total["id_accuracy"] == 100.0
    assert lanes["conditions"]["night"]["lateral_far_m"] == pytest.approx(0.16)
    assert lanes["conditions"]["merging"]["recall"] == 50.0 and "normal" in lanes["conditions"]
    sweep = lanes["sweep"]  # frame 3's lane scores 0.7, the others 0.9
    assert sweep["recall"][sweep["thresholds"].index(0.75)] == pytest.approx(400 / 6, abs=1e-3)


@pytest.mark.slow  # matplotlib
def test_cli_prints_the_lane_section_and_writes_json_and_the_pr_curve(tree, capsys):
    args = ["evaluate", "--data-root", "KLane", "--pred-dir", "pred", "--json", "m.json", "--pr-curve", "pr.png"]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "conf F1 / cls F1" in out and "| pred (strict) |" in out  # the per-cell tables, as before
    assert "Lanes in metres (openlane-2d v1, stations every 1 m)" in out
    assert "| lane F1 (%) | 90.9 |" in out and "| lateral near (m) | 0.06 |" in out
    data = json.loads(Path("m.json").read_text())
    assert data["lanes"]["total"]["f1"] == pytest.approx(100 * 2 * (5 / 6) / (1 + 5 / 6), abs=1e-3)
    png = Path("pr.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5000
    assert main([*args[:5], "--json", "m.json"]) == 2  # exists: refused
    assert "m.json" in capsys.readouterr().err
    assert main([*args[:5], "--no-lanes", "--json", "n.json"]) == 0
    assert "lanes" not in json.loads(Path("n.json").read_text()) and "Lanes in metres" not in capsys.readouterr().out
    assert main([*args[:5], "--station-m", "0"]) == 2
    assert "--station-m" in capsys.readouterr().err


def test_polyline_predictions_are_scored_without_rasterising(tree, tmp_path, capsys):
    index = klane.io.DatasetIndex("KLane")
    truth = {r.ts: label_lanes(klane.io.read_label(r.paths["label"])) for r in index.split("test")}
    for ts, lanes in truth.items():  # a folder of <ts>.json, one per frame
        write_lanes(tmp_path / "poly" / f"{ts}.json", lanes)
    result = M.evaluate(index, "poly")
    assert not result.cells and result.total == {} and result.lanes["total"]["f1"] == 100.0
    write_lanes("frames.json", {ts: lanes for ts, lanes in list(truth.items())[:2]})  # one file keyed by frame
    with pytest.raises(FileNotFoundError, match="000001000000003"):
        M.evaluate(index, "frames.json")
    part = M.evaluate(index, "frames.json", allow_missing=True)
    assert part.missing == ["000001000000003"] and part.lanes["total"]["recall"] == pytest.approx(400 / 6, abs=1e-3)
    assert "sweep" not in part.lanes  # the label's lanes carry no score
    assert main(["evaluate", "--data-root", "KLane", "--pred-dir", "poly", "--json", "p.json"]) == 0
    out = capsys.readouterr().out
    assert "| lane F1 (%) | 100.0 |" in out and "conf F1 / cls F1" not in out
    assert json.loads(Path("p.json").read_text())["total"] == {}
    (tmp_path / "poly" / "000001000000001.json").write_text('{"lanes": [{"id": 9, "points": [[0, 0]]}]}')
    assert main(["evaluate", "--data-root", "KLane", "--pred-dir", "poly"]) == 2
    err = capsys.readouterr().err
    assert "000001000000001.json: lanes[0].id = 9" in err and len(err.strip().splitlines()) == 1
    write_lanes("one.json", truth["000001000000001"])  # one frame's file is no keyed file
    assert main(["evaluate", "--data-root", "KLane", "--pred-dir", "one.json"]) == 2
    assert "one.json: one frame" in capsys.readouterr().err


def test_a_result_with_lanes_reads_back(tree):
    data = M.evaluate(klane.io.DatasetIndex("KLane"), "pred", lanes=True).to_json()
    back = M.EvalResult.from_json(json.loads(json.dumps(data)))
    assert back.to_json() == json.loads(json.dumps(data))
    with pytest.raises(ValueError, match="lanes = "):
        M.EvalResult.from_json({**data, "lanes": [1]})
