"""Every command the way the README writes it: from a fresh folder, with relative paths.

A suite that only passed absolute temporary paths hid a crash in the README's first command (`klane synth
data/sim` joined the relative root twice and failed after all the work, leaving an incomplete tree).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from klane.cli import main
from klane.io import manifest_problems, read_manifest


@pytest.fixture
def fresh(tmp_path, monkeypatch) -> Path:
    """A new, empty current folder."""
    folder = tmp_path / "fresh"
    folder.mkdir()
    monkeypatch.chdir(folder)
    return folder


def _complete(root: str, under: str = ".") -> None:
    manifest = read_manifest(root)
    assert manifest is not None and manifest.complete, root
    assert manifest_problems(root) == [] and manifest.not_written_by_klane(under) == []


@pytest.mark.slow  # ~2.4 s: two syntheses
def test_synth_check_and_overwrite_with_a_nested_relative_out(fresh):
    assert main(["synth", "data/sim", "--frames", "2", "--preset", "small", "--no-camera"]) == 0
    _complete("data/sim")
    assert main(["check", "data/sim"]) == 0
    assert main(["synth", "data/sim", "--frames", "2", "--preset", "small", "--no-camera", "--seed", "3"]) == 2
    assert main(["synth", "data/sim", "--frames", "2", "--preset", "small", "--no-camera", "--overwrite"]) == 0
    _complete("data/sim")
    assert main(["check", "data/sim"]) == 0
    assert sorted(p.name for p in (fresh / "data").iterdir()) == ["sim"]  # no staging folder left beside it


@pytest.mark.slow  # ~0.8 s
def test_synth_into_the_current_folder(fresh):
    assert main(["synth", ".", "--frames", "2", "--preset", "small", "--no-camera"]) == 0
    _complete(".")
    assert main(["check", "."]) == 0


@pytest.mark.slow  # ~3.8 s
def test_export_and_import_bag_then_append(fresh):
    assert main(["synth", "KLane", "--frames", "2", "--preset", "small", "--seed", "1"]) == 0
    assert main(["export-bag", "KLane", "drive.bag"]) == 0
    assert main(["export-bag", "KLane", "lanes", "--lanes", "labels"]) == 0 and (fresh / "lanes").is_dir()
    assert main(["import-bag", "drive.bag", "own", "--conditions", "urban,daylight"]) == 0
    _complete("own")
    assert main(["check", "own"]) == 0
    assert main(["synth", "other", "--frames", "2", "--preset", "small", "--seed", "2", "--no-camera"]) == 0
    assert main(["export-bag", "other", "drive2.bag", "--no-camera"]) == 0
    assert main(["import-bag", "drive2.bag", "own", "--conditions", "highway,night", "--append", "--no-camera"]) == 0
    _complete("own")
    assert sorted(p.name for p in (fresh / "own" / "train").iterdir()) == ["seq_1", "seq_2"]
    assert main(["check", "own"]) == 0


@pytest.mark.slow  # ~2.7 s
def test_heuristic_evaluate_and_stats_with_relative_paths(fresh):
    assert main(["synth", "KLane", "--frames", "4", "--preset", "small", "--no-camera"]) == 0
    assert main(["heuristic", "--data-root", "KLane", "--out", "preds/heuristic"]) == 0
    assert any(Path("preds/heuristic").glob("*.npz"))
    assert main(["evaluate", "--data-root", "KLane", "--pred-dir", "preds/heuristic", "--json", "out/h.json"]) == 0
    assert json.loads(Path("out/h.json").read_text())  # parses, and is not empty
    assert main(["stats", "KLane", "--out", "stats/k"]) == 0
    assert any(Path("stats/k").iterdir())


@pytest.mark.slow
def test_demo_with_a_relative_out(fresh):
    args = ["demo", "--out", "klane-demo", "--frames", "4", "--epochs", "1", "--pictures", "1", "--unseen-frames", "6"]
    assert main(args) == 0
    assert (fresh / "klane-demo" / "metrics.json").is_file() and (fresh / "klane-demo" / "table.md").is_file()
    table = (fresh / "klane-demo" / "table.md").read_text()
    assert "nearest training label (same drive)" in table and "On unseen drives (3 test frames" in table
    summary = json.loads((fresh / "klane-demo" / "demo.json").read_text())
    assert summary["unseen"]["frames"] == 3 and "heuristic" in summary["unseen"]["rows"]
    _complete("klane-demo/data", under="train")  # the demo keeps its input cache in the tree
    ckpt = "klane-demo/run/best.pt"
    assert main(["eval", "--ckpt", ckpt, "--data-root", "klane-demo/data", "--out", "ev", "--device", "cpu"]) == 0
    assert (fresh / "ev" / "metrics.json").is_file()
    assert (
        main(
            [
                "train",
                "--config",
                "demo",
                "--data-root",
                "klane-demo/data",
                "--out",
                "runs/r",
                "--epochs",
                "1",
                "--no-progress",
                "--cache-dir",
                "none",
            ]
        )
        == 0
    )
    assert (fresh / "runs" / "r" / "best.pt").is_file()


@pytest.mark.slow
def test_train_without_out_then_eval_and_infer_in_bf16_with_relative_paths(fresh):
    """`klane train` without --out writes runs/<name>-<time> here; eval and infer take --precision."""
    import sys

    train = Path(__file__).resolve().parent / "train"
    sys.path.insert(0, str(train))
    try:
        import train_fakes

        train_fakes.make_tree("kl")
    finally:
        sys.path.remove(str(train))
    preset = str(train / "tiny_tree_preset.py")
    assert (
        main(
            [
                "train",
                "--config",
                preset,
                "--data-root",
                "kl",
                "--cache-dir",
                "none",
                "--precision",
                "bf16",
                "--dist-timeout",
                "60",
            ]
        )
        == 0
    )
    (run,) = Path("runs").iterdir()
    assert run.name.startswith("tiny-tree-") and (run / "best.pt").is_file()
    ckpt = str(Path("runs") / run.name / "best.pt")
    assert (
        main(["eval", "--ckpt", ckpt, "--data-root", "kl", "--out", "ev", "--precision", "bf16", "--device", "cpu"])
        == 0
    )
    assert json.loads(Path("ev/metrics.json").read_text())["frames"] == 2
    pcd = str(min(Path("kl").glob("train/*/pc/*.pcd")))
    assert (
        main(["infer", "--ckpt", ckpt, pcd, "--out", "out/lanes.json", "--precision", "bf16", "--device", "cpu"]) == 0
    )
    frames = json.loads(Path("out/lanes.json").read_text())["frames"]
    assert frames[Path(pcd).stem.removeprefix("pc_")]["pcd"] == pcd
