"""``klane upgrade`` beside other writers and after faults (issue 26 item 5): it takes the tree lock the app's
saves take, names its temps apart from the app's, removes a killed run's leftovers and finishes the job on a
rerun, and refuses before any write a file to rewrite that is a link out of the tree.
"""

from __future__ import annotations

import os
import pickle
import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import klane.io
import klane.labels
from klane import constants as C
from tests.app import conftest as app_fixtures
from tests.app.tree import SEQ, TS
from tests.hostile.test_app import client_for

_tree_template, tree = app_fixtures._tree_template, app_fixtures.tree
FRAME = "train_a"


def to_legacy(image: np.ndarray) -> np.ndarray:
    """A released label image drawn in older klane's RGB colours instead (what klane upgrade rewrites)."""
    out = np.zeros_like(image)
    for k, colour in enumerate(C.TOOL_LANE_COLOURS_BGR):
        out[(image == np.array(colour, np.uint8)).all(axis=-1)] = C.LEGACY_LABEL_IMAGE_COLOURS_RGB[k]
    return out


def _paths(root: Path, key: str = FRAME) -> dict:
    return klane.io.frame_paths(root, SEQ[key], TS[key], "train")


def _make_legacy(root: Path, keys=("train_a", "train_b")) -> None:
    for key in keys:
        path = _paths(root, key)["bev_image_label"]
        path.write_bytes(pickle.dumps(to_legacy(klane.io.read_bev_image_label(path)), protocol=4))


def _hidden_temps(root: Path) -> list[str]:
    return sorted(os.path.join(d, n) for d, _, names in os.walk(root) for n in names if n.endswith(".tmp"))


def _agree(root: Path, key: str = FRAME) -> int:
    """Cells where the frame's label and the tool's count of its label image differ."""
    paths = _paths(root, key)
    counted = klane.labels.count_label_image(klane.io.read_bev_image_label(paths["bev_image_label"]))
    return int((counted != klane.io.read_label(paths["label"])).sum())


@pytest.mark.slow  # ~1 s
def test_an_app_save_during_upgrade_waits_and_the_label_image_stays_the_labels(tree, monkeypatch):
    """Before: the save went through while upgrade held the older image, which upgrade then wrote over it (label
    new, image old, check OK)."""
    from klane.io import upgrade as U

    _make_legacy(tree, [FRAME])
    client = client_for(tree)
    url = f"/api/frames/{TS[FRAME]}/label"
    version = client.get(url).json()["version"]
    answers = []
    real = U.upgrade_label_image

    def slow_remap(image):  # the app saves the frame while upgrade remaps its older image
        saver = threading.Thread(
            target=lambda: answers.append(
                client.put(url, json={"lanes": {"1": [[3.0, 0.5], [40.0, 0.5]]}, "base_version": version})
            )
        )
        saver.start()
        time.sleep(0.5)
        slow_remap.saver = saver
        return real(image)

    monkeypatch.setattr(U, "upgrade_label_image", slow_remap)
    report = U.upgrade_tree(tree)
    slow_remap.saver.join(timeout=30)
    # the save waited for upgrade's rewrite of the image, then found the frame changed (409, nothing written)
    # or went first; either way the label image is never upgrade's remap of an image the save replaced
    assert report.ok and answers and answers[0].status_code in (200, 409), answers and answers[0].text
    assert _agree(tree) == 0
    assert klane.io.label_image_form(klane.io.read_bev_image_label(_paths(tree)["bev_image_label"])) == "released"


@pytest.mark.slow  # ~1 s
def test_an_app_starting_during_upgrade_leaves_upgrades_temps_alone(tree, monkeypatch):
    """Before: the app's start removed upgrade's temp as a killed save's, and upgrade stopped half done."""
    from klane.app.saving import start_up
    from klane.io import upgrade as U

    _make_legacy(tree)
    from klane.io import pickles

    real = pickles.pickle
    starters = []

    class AppStartsMidWrite:  # pickle, but the app starts while upgrade writes its first label image temp
        HIGHEST_PROTOCOL = real.HIGHEST_PROTOCOL

        @staticmethod
        def dump(obj, f, protocol=None):
            if not starters and "bev_image_label_" in os.readlink(f"/proc/self/fd/{f.fileno()}"):
                starters.append(threading.Thread(target=start_up, args=(tree,)))
                starters[0].start()
                time.sleep(0.5)
            real.dump(obj, f, protocol=protocol)

    monkeypatch.setattr(pickles, "pickle", AppStartsMidWrite)
    report = U.upgrade_tree(tree)
    starters[0].join(timeout=30)
    assert report.ok, report.render()
    assert len(report.rewritten) == 2 and _hidden_temps(tree) == []
    for key in ("train_a", "train_b"):
        assert _agree(tree, key) == 0


def _killed_upgrade(root: Path) -> None:
    """SIGKILL a forked ``upgrade_tree`` just after it wrote its first label image temp (at its rename)."""
    pid = os.fork()
    if pid == 0:
        try:
            from klane.io.upgrade import upgrade_tree

            def hook(event, args):
                if event == "os.rename" and Path(args[0]).name.startswith((".klane-upgrade.", ".bev_image_label_")):
                    os.kill(os.getpid(), signal.SIGKILL)

            sys.addaudithook(hook)
            upgrade_tree(root)
        finally:
            os._exit(3)
    _, status = os.waitpid(pid, 0)
    assert os.WIFSIGNALED(status), "the upgrade ended before it could be killed"


@pytest.mark.slow  # ~0.6 s
def test_a_killed_upgrade_leaves_temps_a_rerun_removes_and_the_rerun_finishes(tree, capsys, monkeypatch):
    from klane.cli import main

    _make_legacy(tree)
    _killed_upgrade(tree)
    assert _hidden_temps(tree), "the kill left no temp"
    monkeypatch.chdir(tree.parent)
    assert main(["upgrade", "KLane"]) == 0
    assert "rewrote 2 file(s)" in capsys.readouterr().out
    assert _hidden_temps(tree) == []
    for key in ("train_a", "train_b"):
        assert _agree(tree, key) == 0
    main(["check", "KLane", "--no-progress"])
    out = capsys.readouterr().out
    assert "incomplete tree" not in out and "older klane's RGB lane colours" not in out


@pytest.mark.slow  # ~1 s
def test_an_old_form_label_image_linked_out_of_the_tree_is_refused_before_any_write(
    snapshot, tree, tmp_path, monkeypatch, capsys
):
    """Before: check and --dry-run passed, then upgrade wrote some files, stopped, and every rerun stopped so."""
    from klane.cli import main

    _make_legacy(tree)
    outside = tmp_path / "elsewhere" / "image.pickle"
    outside.parent.mkdir()
    link = _paths(tree, "train_b")["bev_image_label"]
    outside.write_bytes(link.read_bytes())
    link.unlink()
    link.symlink_to(outside)
    before, kept = snapshot(tree), outside.read_bytes()
    monkeypatch.chdir(tree.parent)
    main(["check", "KLane", "--no-progress"])
    assert f"{link.relative_to(tree)}: a link (to {outside})" in capsys.readouterr().out
    for argv in (["upgrade", "KLane", "--dry-run"], ["upgrade", "KLane"]):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "outside the tree" in err and "nothing was written" in err, err
        assert str(link.relative_to(tree.parent)) in err
    assert snapshot(tree) == before and outside.read_bytes() == kept


@pytest.fixture
def listed_legacy(tmp_path, monkeypatch) -> Path:
    """The io mini tree with older-form label images, every file listed in its manifest (as klane synth leaves
    it), in a fresh current folder: ROOT is "KLane"."""
    from klane.io.manifest import start_manifest
    from tests.io.conftest import make_mini_tree

    root = make_mini_tree(tmp_path / "KLane", np.random.default_rng(0))
    manifest = start_manifest(root, "klane synth 0.1")
    for rec in klane.io.DatasetIndex(root).frames:
        path = rec.paths["bev_image_label"]
        path.write_bytes(pickle.dumps(to_legacy(klane.io.read_bev_image_label(path)), protocol=4))
    manifest.record(*(p for p in root.rglob("*") if p.is_file() and p.name != "klane-manifest.json"))
    manifest.finish()
    monkeypatch.chdir(tmp_path)
    return Path("KLane")


def _kill_upgrade_at(root: Path, prefix: str | tuple[str, ...], nth: int) -> None:
    """SIGKILL a forked ``upgrade_tree`` at its ``nth`` rename of a temp whose name starts with ``prefix``."""
    pid = os.fork()
    if pid == 0:
        try:
            from klane.io.upgrade import upgrade_tree

            seen = [0]

            def hook(event, args):
                if event == "os.rename" and Path(args[0]).name.startswith(prefix):
                    seen[0] += 1
                    if seen[0] == nth:
                        os.kill(os.getpid(), signal.SIGKILL)

            sys.addaudithook(hook)
            upgrade_tree(root)
        finally:
            os._exit(3)
    _, status = os.waitpid(pid, 0)
    assert os.WIFSIGNALED(status), "the upgrade ended before it could be killed"


@pytest.mark.slow  # ~1.5 s
@pytest.mark.parametrize("where", ["after two files", "before the manifest is marked complete"])
def test_a_rerun_after_a_killed_upgrade_lists_every_rewritten_file_and_completes_the_manifest(
    listed_legacy, where, capsys
):
    """Before: the files rewritten before the kill kept their old manifest entries (so klane synth --overwrite
    took them for files klane did not write), and a kill after the last file left the manifest incomplete for
    good (the rerun had nothing to rewrite and returned)."""
    from klane.cli import main
    from klane.io.manifest import read_manifest

    root = listed_legacy
    if where == "after two files":
        _kill_upgrade_at(root, (".klane-upgrade.", ".bev_image_label_"), 3)  # (an older klane's temps: the latter)
    else:
        _kill_upgrade_at(root, ".klane-manifest.json.", 2)
    assert not read_manifest(root).complete
    assert main(["upgrade", "KLane"]) == 0
    capsys.readouterr()
    manifest = read_manifest(root)
    assert manifest.complete and not (root / ".klane-upgrade.log").exists()
    images = [rec.paths["bev_image_label"] for rec in klane.io.DatasetIndex(root).frames]
    assert all(klane.io.label_image_form(klane.io.read_bev_image_label(p)) == "released" for p in images)
    assert [str(p) for p in images if not manifest.unchanged(p)] == []
    assert main(["check", "KLane", "--no-progress"]) == 0, capsys.readouterr().out
