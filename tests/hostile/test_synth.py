"""Hostile conditions for ``klane synth``: a kill mid-write, foreign files under --overwrite, unwritable output.

Each case: exit 2 with one line naming the file or folder and no traceback (or, for the kill, the old tree left
byte-identical and the partial one reported incomplete by ``klane check``), every pre-existing file unchanged.
"""

from __future__ import annotations

import importlib
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from klane.cli import main
from klane.outputs import FolderLock
from klane.sim import generate
from tests.processes import kill_when

gen = importlib.import_module("klane.sim.generate")  # the module (klane.sim.generate is also the function)

SRC = str(Path(gen.__file__).resolve().parents[2])


@pytest.fixture
def old_tree(tmp_path):
    out = tmp_path / "data"
    generate(out, frames=2, seed=3, preset="small", camera=False)
    (out / "notes.txt").write_text("mine, outside the tree")
    return out


def _one_line_error(capsys, name: str) -> str:
    err = capsys.readouterr().err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert name in lines[0], err
    return lines[0]


@pytest.mark.slow  # ~3.1 s
def test_kill_mid_write_keeps_the_old_tree_and_the_partial_one_is_reported(snapshot, old_tree, tmp_path):
    before = snapshot(old_tree)
    staging = gen.tree_swap(old_tree).staging
    env = {**os.environ, "PYTHONPATH": SRC + os.pathsep + os.environ.get("PYTHONPATH", "")}
    cmd = [sys.executable, "-m", "klane", "synth", str(old_tree), "--overwrite", "--frames", "40"]
    kill_when(
        [*cmd, "--preset", "small", "--no-camera", "--seed", "5"],
        lambda: any(staging.glob("train/seq_*/pc/*.pcd")),
        env=env,
        timeout_s=120,
    )
    assert snapshot(old_tree) == before  # nothing of the old tree was touched
    assert main(["check", str(old_tree), "--no-progress"]) == 0
    result = subprocess.run(
        [sys.executable, "-m", "klane", "check", str(staging), "--no-progress"],
        env=env,
        capture_output=True,
        text=True,
        check=False,
    )
    assert result.returncode != 0
    assert "incomplete tree" in result.stdout + result.stderr
    # The next --overwrite clears the leftover (klane's own files) and replaces the tree.
    generate(old_tree, frames=1, seed=6, preset="small", camera=False, overwrite=True)
    assert not staging.exists()
    assert main(["check", str(old_tree), "--no-progress"]) == 0
    assert (old_tree / "notes.txt").read_text() == "mine, outside the tree"


@pytest.mark.slow  # ~2.3 s
@pytest.mark.parametrize("case", ["foreign file", "edited label", "no manifest"])
def test_overwrite_refuses_to_delete_what_klane_did_not_write(snapshot, old_tree, capsys, case):
    if case == "foreign file":
        victim = old_tree / "train" / "seq_1" / "hand_notes.txt"
        victim.write_text("not klane's")
    elif case == "edited label":
        victim = next((old_tree / "test").glob("*.pickle"))
        victim.write_bytes(victim.read_bytes() + b"\0")  # a hand-corrected label, say
    else:
        (old_tree / "klane-manifest.json").unlink()  # a real K-Lane tree, or one from klane 0.1: all foreign
        victim = old_tree / "train"
    before = snapshot(old_tree)
    args = ["synth", str(old_tree), "--overwrite", "--frames", "1", "--preset", "small", "--no-camera"]
    assert main(args) == 2
    line = _one_line_error(capsys, str(victim))
    assert "not written by klane" in line
    assert snapshot(old_tree) == before
    assert not gen.tree_swap(old_tree).staging.exists()


def _make_unwritable(folder: Path) -> None:
    """Read-only for everyone (root too: the immutable flag where chmod is not enough), or skip."""
    folder.chmod(0o555)
    probe = folder / ".probe"
    try:
        probe.write_text("")
    except OSError:
        return
    probe.unlink()
    if shutil.which("chattr") and subprocess.run(["chattr", "+i", str(folder)], check=False).returncode == 0:
        return
    pytest.skip("cannot make a folder unwritable here (root without chattr)")


def _restore(folder: Path) -> None:
    if shutil.which("chattr"):
        subprocess.run(["chattr", "-i", str(folder)], check=False, capture_output=True)
    folder.chmod(0o755)


@pytest.mark.parametrize("case", ["new tree", "overwrite"])
def test_unwritable_output_fails_before_the_work(snapshot, tmp_path, capsys, monkeypatch, case):
    parent = tmp_path / "ro"
    parent.mkdir()
    out = parent / "data"
    if case == "overwrite":
        generate(out, frames=1, seed=3, preset="small", camera=False)
    before = snapshot(parent)

    def no_work(*args, **kwargs):
        raise AssertionError("frames simulated before the output folder was found unwritable")

    monkeypatch.setattr(gen, "run_tasks", no_work)
    _make_unwritable(parent)
    try:
        args = ["synth", str(out), "--frames", "1", "--preset", "small", "--no-camera"]
        assert main(args + (["--overwrite"] if case == "overwrite" else [])) == 2
    finally:
        _restore(parent)
    line = _one_line_error(capsys, str(parent))
    assert "not writable" in line
    assert snapshot(parent) == before


@pytest.mark.slow  # ~0.8 s
def test_a_second_overwrite_refuses_while_one_is_building(snapshot, old_tree, capsys):
    """Two writers: the staging folder of a running --overwrite (held under flock) is not taken over."""
    staging = gen.tree_swap(old_tree).staging
    staging.mkdir()
    kio_manifest = importlib.import_module("klane.io.manifest")
    kio_manifest.start_manifest(staging, gen.WRITER)  # what a running synth has written so far
    before, staged = snapshot(old_tree), snapshot(staging)
    held = FolderLock(staging)  # as the running synth holds it
    try:
        args = ["synth", str(old_tree), "--overwrite", "--frames", "1", "--preset", "small", "--no-camera"]
        assert main(args) == 2
    finally:
        held.close()
    line = _one_line_error(capsys, str(staging))
    assert "another klane synth" in line
    assert snapshot(old_tree) == before and snapshot(staging) == staged


@pytest.mark.slow  # ~2.2 s
def test_kill_during_the_swap_is_reported_and_the_next_overwrite_recovers(old_tree, monkeypatch):
    """A kill between moving the old tree out and the new one in: klane check says so; --overwrite recovers."""
    staging = gen.tree_swap(old_tree).staging
    real_rename = os.rename

    def rename(src, dst):
        if str(src).startswith(str(staging)) and Path(src).name == "test":
            raise RuntimeError("killed")  # train/ is in, test/ and the descriptions are not
        real_rename(src, dst)

    monkeypatch.setattr(gen.os, "rename", rename)
    with pytest.raises(RuntimeError, match="killed"):
        generate(old_tree, frames=2, seed=8, preset="small", camera=False, overwrite=True)
    monkeypatch.setattr(gen.os, "rename", real_rename)
    assert main(["check", str(old_tree), "--no-progress"]) != 0
    generate(old_tree, frames=2, seed=8, preset="small", camera=False, overwrite=True)
    assert main(["check", str(old_tree), "--no-progress"]) == 0
    assert (old_tree / "notes.txt").read_text() == "mine, outside the tree"
    leftovers = [p.name for p in old_tree.parent.iterdir() if p.name.startswith(f".{old_tree.name}.")]
    assert leftovers == []
