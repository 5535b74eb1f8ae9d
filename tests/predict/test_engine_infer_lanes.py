"""klane infer's lanes: scored polylines ordered along each connected run, keyed by frame (pc_<ts>.pcd -> <ts>), in
the polyline file form klane evaluate reads (one JSON keyed by frame, or one file per frame)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "heuristic"))
from heuristic_clouds import write_mini_tree

from klane.cli import main
from klane.io import DatasetIndex, read_lanes
from klane.models import build, save_checkpoint
from klane.predict.predictor import HeuristicPredictor
from klane.predict.split import infer_clouds

TINY = {"encoder_channels": 4, "hidden_dim": 64, "heads": 2, "dim_head": 8, "mlp_dim": 32, "c_out": 8, "head_hidden": 8}


@pytest.fixture(scope="module")
def tree(tmp_path_factory):
    root = tmp_path_factory.mktemp("klane")
    write_mini_tree(root, np.random.default_rng(5), frames_per_seq=2)
    return root


@pytest.mark.slow  # the heuristic over two clouds
def test_heuristic_lanes_are_runs_along_the_lane_keyed_by_frame(tree):
    tests = DatasetIndex(tree).split("test")
    pcds = [r.paths["pc"] for r in tests]
    result = infer_clouds(HeuristicPredictor(), pcds)
    assert (result["format"], result["version"], result["units"]) == ("klane-lanes", 1, "m")
    assert list(result["frames"]) == [r.ts for r in tests]  # pc_<ts>.pcd -> <ts>
    lanes = [lane for frame in result["frames"].values() for lane in frame["lanes"]]
    assert lanes, "the painted clouds have lanes"
    for lane in lanes:
        pts = np.asarray(lane["points"])
        assert 0 <= lane["id"] <= 5 and 0.5 <= lane["score"] <= 1 and np.all(np.diff(pts[:, 0]) > 0)
        assert np.all(np.abs(np.diff(pts[:, 1])) < 1.0), "no zig-zag between lines: neighbouring rows only"


@pytest.mark.slow  # a tiny network over two clouds, then klane evaluate of its lane files
def test_cli_writes_lane_files_that_klane_evaluate_reads(tree, tmp_path, monkeypatch, capsys):
    torch.manual_seed(0)
    ckpt = save_checkpoint(tmp_path / "tiny.pt", build("pillars-gfc-t3", **TINY), epoch=1)
    tests = DatasetIndex(tree).split("test")
    pcds = [str(r.paths["pc"]) for r in tests]
    monkeypatch.chdir(tmp_path)
    assert (
        main(
            [
                "infer",
                "--ckpt",
                str(ckpt),
                *pcds,
                "--out",
                "lanes.json",
                "--lanes-dir",
                "lanes",
                "--pred-dir",
                "pred",
                "--device",
                "cpu",
            ]
        )
        == 0
    )
    keyed = read_lanes("lanes.json")
    assert set(keyed) == {r.ts for r in tests}
    for r in tests:
        one = read_lanes(Path("lanes") / f"{r.ts}.json")
        assert [(v.id, v.score) for v in one] == [(v.id, v.score) for v in keyed[r.ts]]
        assert json.loads((Path("lanes") / f"{r.ts}.json").read_text())["pcd"] == str(r.paths["pc"])
        assert (Path("pred") / f"{r.ts}.npz").is_file()  # named so that klane evaluate finds it
    capsys.readouterr()
    for source in ("lanes.json", "lanes", "pred"):
        assert main(["evaluate", "--data-root", str(tree), "--pred-dir", source]) == 0, source
        assert "Lanes in metres" in capsys.readouterr().out
    assert main(["infer", "--ckpt", str(ckpt), pcds[0], pcds[0], "--device", "cpu", "--overwrite"]) == 2
    assert "a second cloud of frame" in capsys.readouterr().err
    assert main(["infer", "--ckpt", str(ckpt), pcds[0], "--lanes-dir", "lanes"]) == 2  # exists: refused
    assert f"{tests[0].ts}.json" in capsys.readouterr().err
