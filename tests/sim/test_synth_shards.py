"""klane synth OUT --shard I/K: the shards of a tree written into one OUT equal the one-process tree byte for byte
(the manifest aside: it holds times), klane check passes, a shard killed mid-way is rerun alone, and shards of
other arguments are refused."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from processes import kill_when

from klane.cli import main

REPO = Path(__file__).resolve().parents[2]
ARGS = ["--frames", "8", "--preset", "small", "--pcd-format", "binary", "--no-camera", "--seed", "3"]  # 2 sequences


def _files(root: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes()
        for p in sorted(root.rglob("*"))
        if p.is_file() and p.name != "klane-manifest.json"
    }


@pytest.mark.slow  # ~20 s of simulation: 8 frames once, then again in 2 shards (one of them killed and rerun)
def test_shards_equal_one_process_and_a_killed_shard_reruns_alone(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["synth", "one", *ARGS]) == 0
    one = _files(Path("one"))
    env = dict(os.environ, PYTHONPATH=str(REPO / "src"), OMP_NUM_THREADS="1")
    pcs = Path("sh/train/seq_1/pc")
    kill_when(
        [sys.executable, "-m", "klane", "synth", "sh", *ARGS, "--shard", "0/2"],
        lambda: pcs.is_dir() and any(pcs.iterdir()),
        env=env,
        cwd=tmp_path,
    )
    assert 0 < len(list(pcs.iterdir())) < 4, "shard 0 was killed mid-way"
    stale = pcs / ".pc_000000000000000.pcd.abcd1234.tmp"  # what a kill during a write leaves
    stale.write_bytes(b"half")
    capsys.readouterr()
    assert main(["synth", "sh", *ARGS, "--shard", "1/2"]) == 0
    assert "the last shard to end finishes" in capsys.readouterr().out
    assert not Path("sh/description_frames_test.txt").exists()
    assert main(["synth", "sh", *ARGS[:-1], "4", "--shard", "0/2"]) == 2  # another seed: refused
    assert "seed=3 there, 4 here" in capsys.readouterr().err
    assert main(["synth", "sh", *ARGS, "--shard", "0/2"]) == 0  # the killed shard, rerun alone: it finishes
    assert "the tree is finished" in capsys.readouterr().out
    assert not stale.exists() and not Path("sh/.klane-synth-shards").exists()
    assert _files(Path("sh")) == one
    assert main(["check", "sh", "--no-progress"]) == 0
    assert main(["synth", "sh", *ARGS, "--shard", "0/2"]) == 2  # a finished tree is not written into again
    assert main(["synth", "sh2", *ARGS, "--shard", "0/2", "--overwrite"]) == 2
