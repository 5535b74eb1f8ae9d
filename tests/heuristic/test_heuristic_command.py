"""`klane heuristic` on a mini K-Lane tree: one prediction per frame, readable by klane evaluate, overwrite rules."""

from __future__ import annotations

import numpy as np
import pytest
from heuristic_clouds import write_mini_tree

from klane import metrics
from klane.cli import main
from klane.io import DatasetIndex


@pytest.fixture(scope="module")
def tree(tmp_path_factory):
    root = tmp_path_factory.mktemp("klane")
    frames = write_mini_tree(root, np.random.default_rng(3))
    return root, frames


@pytest.mark.slow  # ~0.9 s: the heuristic on every test frame
def test_writes_one_prediction_per_test_frame_and_scores_high(tree, tmp_path, capsys):
    root, frames = tree
    out = tmp_path / "pred"
    assert main(["heuristic", "--data-root", str(root), "--out", str(out)]) == 0
    test_ts = sorted(ts for _, ts, split in frames if split == "test")
    assert sorted(p.stem for p in out.glob("*.npz")) == test_ts
    pred = metrics.read_prediction(out / f"{test_ts[0]}.npz")
    assert pred["conf"].shape == (144, 144) and pred["cls"].dtype == np.uint8
    assert set(np.unique(pred["cls"])) <= {1, 2, 3, 4, 255}
    result = metrics.evaluate(DatasetIndex(root), out)
    assert result.frames == len(test_ts)
    assert result.total["conf"] > 85.0  # percent; the frames are clean straight roads
    assert "wrote 2 predictions" in capsys.readouterr().out


def test_refuses_to_overwrite_unless_asked(tree, tmp_path, capsys):
    root, _ = tree
    out = tmp_path / "pred"
    args = ["heuristic", "--data-root", str(root), "--out", str(out), "--split", "train"]
    assert main(args) == 0
    assert main(args) == 2
    assert "already exists" in capsys.readouterr().err
    assert main([*args, "--overwrite", "--workers", "2"]) == 0


def test_workers_give_the_same_files(tree, tmp_path):
    root, _ = tree
    a, b = tmp_path / "a", tmp_path / "b"
    assert main(["heuristic", "--data-root", str(root), "--out", str(a)]) == 0
    assert main(["heuristic", "--data-root", str(root), "--out", str(b), "--workers", "2"]) == 0
    names = sorted(p.name for p in a.glob("*.npz"))
    assert len(names) == 2 and names == sorted(p.name for p in b.glob("*.npz"))  # both wrote every test frame
    for name in names:
        pa, pb = metrics.read_prediction(a / name), metrics.read_prediction(b / name)
        assert (pa["conf"] > 0.5).any()  # a prediction with lanes in it, not two empty maps that agree
        assert np.array_equal(pa["cls"], pb["cls"]) and np.array_equal(pa["conf"], pb["conf"])


def test_parameters_and_bad_input(tree, tmp_path, capsys):
    root, _ = tree
    out = tmp_path / "pred"
    # A threshold above any paint finds nothing: every prediction is empty.
    assert main(["heuristic", "--data-root", str(root), "--out", str(out), "--set", "threshold=1000"]) == 0
    assert all(not metrics.read_prediction(p)["conf"].any() for p in out.glob("*.npz"))
    assert main(["heuristic", "--data-root", str(root), "--out", str(out), "--set", "thresh=3"]) == 2
    assert "thresh" in capsys.readouterr().err
    assert main(["heuristic", "--data-root", str(tmp_path / "nope"), "--out", str(out)]) == 2
    assert "not found" in capsys.readouterr().err
