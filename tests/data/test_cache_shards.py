"""klane cache --shard I/N: shards filling one shared folder give the bytes of a one-process fill, a shard killed
mid-way is rerun alone (its entries kept, its temp files removed), and a trainer's dataset then reads every frame
from the shared cache without parsing a cloud."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "train"))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import train_fakes
from processes import kill_when

from klane.cli import main
from klane.data import LaneDataset
from klane.data.prepare import cache_frames

REPO = Path(__file__).resolve().parents[2]


def _entries(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


@pytest.mark.slow  # ~6 s: a killed shard in a fresh interpreter
def test_shards_into_one_folder_equal_one_process_and_a_killed_shard_reruns_alone(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    train_fakes.make_tree(Path("kl"), n_train=30, n_test=4, num_points=30000)
    assert main(["cache", "--data-root", "kl", "--cache-dir", "one", "--no-progress"]) == 0
    one = _entries(Path("one"))
    assert len(one) == 34
    shared = Path("shared")
    shared.mkdir()
    mine = {f"{r.ts}.proj.v3.bin" for r in cache_frames("kl")[0::2]}
    env = dict(os.environ, PYTHONPATH=str(REPO / "src"))
    kill_when(
        [
            sys.executable,
            "-m",
            "klane",
            "cache",
            "--data-root",
            "kl",
            "--cache-dir",
            "shared",
            "--shard",
            "0/2",
            "--no-progress",
        ],
        lambda: len(list(shared.glob("*.bin"))) >= 2,
        env=env,
        cwd=tmp_path,
    )
    written = {p.name for p in shared.glob("*.bin")}
    assert written and written < mine, "the shard was killed mid-way"
    stale = shared / f".{min(mine - written)}.abcd1234.tmp"  # a write the kill cut short
    stale.write_bytes(b"KLCACHE3 half")
    foreign = shared / ".notes.abcd1234.tmp"  # not this shard's: another writer's, left alone
    foreign.write_bytes(b"")
    capsys.readouterr()
    assert main(["cache", "--data-root", "kl", "--cache-dir", "shared", "--shard", "0/2", "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert f"built {len(mine) - len(written)}, kept {len(written)} of its 17 frames (34 in all)" in out, out
    assert not stale.exists() and foreign.exists()
    foreign.unlink()
    assert main(["cache", "--data-root", "kl", "--cache-dir", "shared", "--shard", "1/2", "--no-progress"]) == 0
    assert _entries(shared) == one  # the same entries, byte for byte
    # a trainer's dataset reads every frame from the shared cache: no cloud is parsed
    monkeypatch.setattr("klane.data.dataset.read_pcd", lambda *a, **k: pytest.fail("a cloud was parsed"))
    for split in ("train", "test"):
        ds = LaneDataset("kl", split, "proj", cache_dir=shared, sparse=True)
        assert all(np.asarray(ds[i]["proj.values"]).size for i in range(len(ds)))


def test_shard_option_is_checked(tmp_path, capsys):
    train_fakes.make_tree(tmp_path / "kl", n_train=1, n_test=1)
    for bad in ("2/2", "1", "a/b", "0/0", "1/-2"):
        assert (
            main(["cache", "--data-root", str(tmp_path / "kl"), "--cache-dir", str(tmp_path / "c"), "--shard", bad])
            == 2
        )
        assert "--shard" in capsys.readouterr().err
