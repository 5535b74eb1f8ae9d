"""Dead ends after faults: a killed import, a killed or interrupted ``eval --overwrite``,
an import that fails midway into a relative OUT. After each, rerunning the same command just works, nothing the
user had is changed, and no hidden leftover stays behind.

The kills are real SIGKILLs of real ``klane`` processes; the process is slowed down (a sleep after each file it
writes) only so that the kill lands in the middle of its work.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

import klane
from klane.cli import main
from klane.io.check import check_tree
from tests.bag.bags import NS, drive, make_jpeg, make_points, write_bag
from tests.processes import kill_when

SRC = str(Path(klane.__file__).resolve().parents[1])  # the klane under test, also in the subprocesses
ENV = {**os.environ, "PYTHONPATH": SRC + os.pathsep + os.environ.get("PYTHONPATH", "")}

# Runs `klane ARGV` with MODULE.NAME slowed down by 0.3 s a call.
SLOWED = """
import sys, time, importlib
module = importlib.import_module(sys.argv[1])
real = getattr(module, sys.argv[2])
def slowed(*args, **kwargs):
    out = real(*args, **kwargs)
    time.sleep(0.3)
    return out
setattr(module, sys.argv[2], slowed)
from klane.cli import main
sys.exit(main(sys.argv[3:]))
"""


def hidden(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))


def kill_klane_when(argv: list[str], slowed: tuple[str, str], ready, cwd: Path | None = None) -> None:
    """Start ``klane argv`` (``slowed`` = (module, function) made slow), SIGKILL it once ``ready()`` is true."""
    kill_when([sys.executable, "-c", SLOWED, *slowed, *argv], ready, env=ENV, cwd=cwd)


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    return write_bag(tmp_path_factory.mktemp("bags") / "drive.bag", "ros1", drive(8, n=2000))


def _written(pattern_root: Path, pattern: str):
    return lambda: any(pattern_root.glob(pattern))


# ---- item 5: a killed import is not a dead end -------------------------------------------------------------------


@pytest.mark.slow
def test_rerun_after_a_killed_first_import_just_works(bag, tmp_path, capsys):
    out = tmp_path / "out"
    argv = ["import-bag", str(bag), str(out), "--conditions", "urban,daylight"]
    kill_klane_when(argv, ("klane.io", "write_pillars"), _written(out, ".klane-import-new/train/seq_1/pc/*.pcd"))
    assert main(argv) == 0, capsys.readouterr().err  # the same command again: no --append, nothing removed by hand
    report = check_tree(out, depth="deep")
    assert report.ok, report.render()
    assert len(list((out / "train" / "seq_1" / "pc").iterdir())) == 8
    assert hidden(out) == []


@pytest.mark.slow
def test_a_killed_append_leaves_the_tree_as_it_was(snapshot, bag, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["import-bag", str(bag), str(out), "--conditions", "urban,daylight"]) == 0
    before = snapshot(out)
    argv = ["import-bag", str(bag), str(out), "--conditions", "highway,night", "--append", "--time-offset", "50"]
    kill_klane_when(argv, ("klane.io", "write_pillars"), _written(out, ".klane-import-new/train/seq_2/pc/*.pcd"))
    visible = {k: v for k, v in snapshot(out).items() if "/.klane-import-new/" not in k}
    assert visible == before  # the manifest too: the tree is untouched until the sequence moves in
    assert main(argv) == 0, capsys.readouterr().err
    assert sorted(p.name for p in (out / "train").iterdir()) == ["seq_1", "seq_2"]
    assert check_tree(out, depth="quick").ok and hidden(out) == []


def test_a_kill_between_moving_the_sequence_in_and_listing_it_is_completed(bag, tmp_path, monkeypatch, capsys):
    import klane.io.manifest as manifest_module

    out = tmp_path / "out"
    argv = ["import-bag", str(bag), str(out), "--conditions", "urban"]
    real_finish = manifest_module.Manifest.finish

    def killed(self):
        raise KeyboardInterrupt  # as a kill would stop it: after the rename, before the manifest lists the sequence

    monkeypatch.setattr(manifest_module.Manifest, "finish", killed)
    assert main(argv) == 130
    monkeypatch.setattr(manifest_module.Manifest, "finish", real_finish)
    assert (out / "train" / "seq_1").is_dir()
    assert main(argv) == 2  # done after all: the next run lists it, then refuses to import it twice
    assert "--append" in capsys.readouterr().err
    report = check_tree(out, depth="quick")
    assert report.ok, report.render()
    assert hidden(out) == []


def test_leftovers_of_a_killed_first_import_by_an_older_klane_are_cleared(bag, tmp_path, capsys):
    """klane 0.2 left .klane-import-seq_1/, an empty test/ and an incomplete manifest: "pass --append", then
    "--append: not a K-Lane tree"."""
    from klane.io.manifest import start_manifest

    out = tmp_path / "out"
    (out / ".klane-import-seq_1" / "train" / "seq_1" / "pc").mkdir(parents=True)
    (out / "test").mkdir()
    start_manifest(out, "klane import-bag 0.2.0")
    assert main(["import-bag", str(bag), str(out), "--conditions", "urban"]) == 0, capsys.readouterr().err
    assert check_tree(out, depth="quick").ok and hidden(out) == []


def test_an_older_klanes_leftover_holding_more_than_a_sequence_is_left_alone(snapshot, bag, tmp_path, caplog):
    out = tmp_path / "out"
    legacy = out / ".klane-import-seq_1"
    (legacy / "train" / "seq_1" / "pc").mkdir(parents=True)
    (legacy / "notes.txt").write_text("mine\n")  # not what klane 0.2 staged there
    before = snapshot(legacy)
    with caplog.at_level("WARNING"):
        main(["import-bag", str(bag), str(out), "--conditions", "urban"])
    assert snapshot(legacy) == before and (legacy / "train" / "seq_1" / "pc").is_dir()
    assert any("leaving" in r.getMessage() and str(legacy) in r.getMessage() for r in caplog.records)


@pytest.mark.slow  # ~0.9 s
def test_a_staging_folder_klane_did_not_make_is_refused(snapshot, bag, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["import-bag", str(bag), str(out), "--conditions", "urban"]) == 0
    mine = out / ".klane-import-new"
    mine.mkdir()
    (mine / "notes.txt").write_text("mine\n")
    before = snapshot(out)
    capsys.readouterr()
    assert main(["import-bag", str(bag), str(out), "--conditions", "urban", "--append", "--time-offset", "50"]) == 2
    err = capsys.readouterr().err
    assert str(mine) in err and "not its build folder" in err and "Traceback" not in err
    assert snapshot(out) == before


# ---- item 1: a relative OUT whose import fails midway leaves OUT as it was -------------------------------------


def _failing_midway_bag(path: Path) -> Path:
    """Three clouds; the third is stamped 2,000,000 s, past the 6 digits of a K-Lane time string."""
    events = []
    for i, sec in enumerate((100, 101, 2_000_000)):
        events.append(("image", sec * NS - 1000, sec * NS - 1000, make_jpeg(seed=i)))
        events.append(("cloud", sec * NS, sec * NS, make_points(500, i), 500, 1))
    return write_bag(path, "ros1", events)


@pytest.mark.slow  # ~1.1 s
def test_relative_out_import_failing_midway_leaves_out_as_it_was(snapshot, bag, tmp_path, monkeypatch, capsys):
    fresh = tmp_path / "fresh"
    fresh.mkdir()
    monkeypatch.chdir(fresh)
    _failing_midway_bag(fresh / "bad.bag")
    assert main(["import-bag", "bad.bag", "out", "--conditions", "urban"]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and "time string" in err
    assert sorted(p.name for p in fresh.iterdir()) == ["bad.bag"]  # no out/, nothing in it
    assert main(["import-bag", str(bag), "tree", "--conditions", "urban"]) == 0
    before = snapshot(fresh / "tree")
    assert main(["import-bag", "bad.bag", "tree", "--conditions", "urban", "--append"]) == 2
    assert snapshot(fresh / "tree") == before and hidden(fresh / "tree") == []


# ---- item 11: eval --overwrite after a kill ---------------------------------------------------------------------


@pytest.mark.slow
def test_eval_overwrite_killed_mid_run_keeps_the_old_results_and_leaves_nothing(snapshot, sim_tree, tmp_path, capsys):
    out = tmp_path / "ev"
    argv = ["eval", "--model", "heuristic", "--data-root", str(sim_tree), "--out", str(out)]
    assert main(argv) == 0
    before = snapshot(out)
    kill_klane_when(
        [*argv, "--overwrite"],
        ("klane.predict.split", "write_prediction"),
        lambda: any(out.glob(".*/predictions/*.npz")) or any(out.glob(".predictions.*/*.npz")),
    )
    assert {k: v for k, v in snapshot(out).items() if "/." not in k[len(str(out)) :]} == before
    assert main([*argv, "--overwrite"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["metrics.json", "predictions", "table.md"]  # no hidden leftover


@pytest.mark.slow  # ~1.8 s
def test_eval_interrupted_mid_swap_never_shows_new_predictions_beside_old_metrics(sim_tree, tmp_path, monkeypatch):
    out = tmp_path / "ev"
    argv = ["eval", "--model", "heuristic", "--data-root", str(sim_tree), "--out", str(out)]
    assert main(argv) == 0
    old_metrics = (out / "metrics.json").read_bytes()
    real_rename = os.rename

    def rename(src, dst):
        if Path(src).name == "table.md" and Path(dst).parent == out:
            raise KeyboardInterrupt  # killed with the new predictions in, the new table and metrics not yet
        real_rename(src, dst)

    monkeypatch.setattr(os, "rename", rename)
    assert main([*argv, "--overwrite", "--max-frames", "1"]) == 130
    monkeypatch.setattr(os, "rename", real_rename)
    metrics = out / "metrics.json"
    assert not metrics.exists() or metrics.read_bytes() != old_metrics  # never the old scores beside new predictions
    assert main([*argv, "--overwrite", "--max-frames", "2"]) == 0  # the next run completes the swap, then replaces it
    assert sorted(p.name for p in out.iterdir()) == ["metrics.json", "predictions", "table.md"]
    assert len(list((out / "predictions").iterdir())) == 2


def test_eval_removes_the_staging_folders_older_versions_left(sim_tree, tmp_path):
    out = tmp_path / "ev"
    argv = ["eval", "--model", "heuristic", "--data-root", str(sim_tree), "--out", str(out)]
    assert main(argv) == 0
    left = out / ".predictions.k2j4_x9q.new"
    left.mkdir()
    (left / "000000000000001.npz").write_bytes(b"a partial prediction")
    mine = out / ".predictions.mine.new"
    mine.mkdir()
    (mine / "notes.txt").write_text("not a prediction\n")
    assert main([*argv, "--overwrite"]) == 0
    assert hidden(out) == [mine.name] and (mine / "notes.txt").read_text() == "not a prediction\n"


# ---- the mechanism itself -------------------------------------------------------------------------------------


def _swap(home: Path):
    from klane.outputs import StagedSwap, staging_inside

    return StagedSwap(home, staging_inside(home, "test"), "klane test 0")


def test_a_swap_interrupted_at_any_rename_is_completed_by_the_next_run(tmp_path, monkeypatch):
    parts = ("a", "b", "c")
    for k in range(2 * len(parts) + 1):  # every rename of the swap (3 out, 3 in) and none
        home = tmp_path / f"home{k}"
        home.mkdir()
        for p in parts:
            (home / p).write_text("old")
        (home / "mine.txt").write_text("mine")
        swap = _swap(home)
        for p in parts:
            (swap.start(parts) if p == "a" else swap.staging).joinpath(p).write_text("new")
        real, calls = os.rename, []

        def rename(src, dst, real=real, calls=calls, k=k):
            calls.append(src)
            if len(calls) == k + 1:
                raise KeyboardInterrupt  # killed before this rename
            real(src, dst)

        monkeypatch.setattr(os, "rename", rename)
        try:
            swap.finish()
        except KeyboardInterrupt:
            swap.release()
        monkeypatch.setattr(os, "rename", real)
        _swap(home).recover()
        assert {p.name: p.read_text() for p in home.iterdir()} == {
            "a": "new",
            "b": "new",
            "c": "new",
            "mine.txt": "mine",
        }, k


def test_a_marker_naming_paths_outside_is_not_followed(tmp_path):
    import json

    home = tmp_path / "home"
    home.mkdir()
    victim = tmp_path / "victim.txt"
    victim.write_text("keep me")
    swap = _swap(home)
    swap.start(("a",))
    mark = swap.staging / ".klane-staging.json"
    data = json.loads(mark.read_text())
    data.update(phase="complete", parts=["../victim.txt"], present=[])
    mark.write_text(json.dumps(data))
    swap.release()
    with pytest.raises(ValueError, match="not its build folder"):
        _swap(home).recover()
    assert victim.read_text() == "keep me" and swap.staging.is_dir()
