"""Inputs that are not regular files: a FIFO (or a device, a folder) where a tree's file belongs is refused with
one line naming it, never opened blocking: ``open`` of a FIFO waits forever for a writer (klane.io.files)."""

from __future__ import annotations

import os
import pickle
import signal
from pathlib import Path

import numpy as np
import pytest

import klane.io as kio
from klane.cli import main
from klane.io.files import NotRegularFileError, open_regular, read_regular
from tests.io.conftest import make_mini_tree
from tests.io.test_upgrade import LEGACY_RASTER


@pytest.fixture
def deadline():
    """Fail (instead of hanging the suite) when the code under test blocks for 20 s."""

    def expired(signum, frame):
        raise AssertionError("blocked for 20 s: a FIFO was opened as if it were a file")

    old = signal.signal(signal.SIGALRM, expired)
    signal.alarm(20)
    yield
    signal.alarm(0)
    signal.signal(signal.SIGALRM, old)


def _fifo_instead_of(path: Path) -> Path:
    path.unlink()
    os.mkfifo(path)
    return path


@pytest.mark.parametrize("what", ["fifo", "folder", "device"])
def test_open_regular_refuses_what_is_not_a_file(tmp_path, deadline, what):
    path = tmp_path / "x.pcd"
    if what == "fifo":
        os.mkfifo(path)
    elif what == "folder":
        path.mkdir()
    else:
        path = Path("/dev/zero")  # reading it would never end
    with pytest.raises(NotRegularFileError, match=f"{path}: a .*, not a regular file"):
        open_regular(path)
    with pytest.raises(ValueError, match="not a regular file"):
        read_regular(path, 100)


def test_open_regular_follows_a_link_to_a_file(tmp_path):
    (tmp_path / "a").write_bytes(b"abc")
    (tmp_path / "b").symlink_to("a")
    assert read_regular(tmp_path / "b") == b"abc"
    with pytest.raises(ValueError, match="3 bytes, more than the 2"):
        read_regular(tmp_path / "b", 2)


def _one_line(capsys, path: Path) -> str:
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.startswith("klane ")]  # a progress bar may precede it
    assert len(lines) == 1 and "Traceback" not in err, err
    assert str(path) in lines[0] and "FIFO" in lines[0], err
    return lines[0]


@pytest.mark.slow  # ~1 s
def test_heuristic_and_export_bag_refuse_a_fifo_cloud(sim_tree_copy, tmp_path, capsys, deadline):
    pytest.importorskip("rosbags")
    cloud = _fifo_instead_of(kio.DatasetIndex(sim_tree_copy).frames[0].paths["pc"])
    assert main(["heuristic", "--data-root", str(sim_tree_copy), "--out", str(tmp_path / "pred")]) == 2
    _one_line(capsys, cloud)
    assert main(["export-bag", str(sim_tree_copy), str(tmp_path / "out.bag")]) == 2
    _one_line(capsys, cloud)
    assert not (tmp_path / "out.bag").exists()


@pytest.mark.slow  # ~1 s
def test_upgrade_names_a_fifo_cloud_as_a_problem(tmp_path, capsys, deadline):
    """upgrade leaves a file it cannot rewrite alone and names it (exit 1, as for any other such file)."""
    root = make_mini_tree(tmp_path / "KLane", np.random.default_rng(0))
    frames = kio.DatasetIndex(root).frames
    for rec in frames:
        rec.paths["bev_image"].write_bytes(pickle.dumps(LEGACY_RASTER, protocol=4))  # recomputed from the cloud
    cloud = _fifo_instead_of(frames[-1].paths["pc"])
    assert main(["upgrade", str(root)]) == 1
    problems = [line for line in capsys.readouterr().out.splitlines() if line.strip().startswith("problem:")]
    assert len(problems) == 1 and f"{cloud}: a FIFO, not a regular file" in problems[0]


@pytest.mark.parametrize("kind", ["label", "description", "calib", "test descriptions", "pcd header"])
def test_tree_readers_refuse_a_fifo(tmp_path, deadline, kind):
    readers = {
        "label": kio.read_label,
        "description": kio.read_description,
        "calib": kio.read_calib,
        "test descriptions": kio.read_test_descriptions,
        "pcd header": kio.read_pcd_header,
    }
    path = tmp_path / "file"
    os.mkfifo(path)
    with pytest.raises(ValueError, match="a FIFO, not a regular file"):
        readers[kind](path)


@pytest.mark.slow  # ~0.5 s: builds the app test tree
def test_the_app_answers_a_calibration_save_over_a_fifo(tmp_path, deadline):
    """A FIFO as calib_seq.txt: the save blocked forever holding the app's write lock; now one clear answer and
    the next request is served."""
    pytest.importorskip("fastapi.testclient")
    from tests.app.tree import CALIB, build_tree
    from tests.hostile.test_app import calib_values, client_for

    root = build_tree(tmp_path / "KLane")
    calib = root / "train" / "seq_1" / "calib_seq.txt"
    client = client_for(root)
    version = client.get("/api/sequences/seq_1/calib").json()["version"]
    _fifo_instead_of(calib)
    body = {"values": calib_values(fx=CALIB.fx + 1), "base_version": version}
    res = client.put("/api/sequences/seq_1/calib", json=body)
    assert 400 <= res.status_code < 500 and "FIFO" in res.json()["detail"], res.text
    assert client.get("/api/info").status_code == 200
