"""explain_frame and `klane explain` on a mini K-Lane tree with a tiny checkpoint."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "heuristic"))
from heuristic_clouds import write_mini_tree

from klane.cli import main
from klane.explain.frame import explain_frame
from klane.io import DatasetIndex
from klane.models import build, save_checkpoint

TINY = {"encoder_channels": 4, "hidden_dim": 64, "heads": 2, "dim_head": 8, "mlp_dim": 32, "c_out": 8, "head_hidden": 8}


@pytest.fixture(scope="module")
def tree(tmp_path_factory):
    root = tmp_path_factory.mktemp("klane")
    frames = write_mini_tree(root, np.random.default_rng(5), frames_per_seq=2)
    return root, frames


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    torch.manual_seed(0)
    model = build("pillars-gfc-t3", **TINY)
    return save_checkpoint(tmp_path_factory.mktemp("ckpt") / "tiny.pt", model, epoch=1)


@pytest.mark.slow  # ~1.3 s
def test_explain_frame_pictures(tree):
    root, frames = tree
    torch.manual_seed(0)
    model = build("pillars-gfc-t3", **TINY)
    ts = frames[1][1]
    images = explain_frame(model, DatasetIndex(root), ts, query=(60, 50))
    assert sorted(images) == ["attention", "features", "input"]
    for img in images.values():
        assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3 and min(img.shape[:2]) > 100
    # The attention figure holds one BEV panel per block (3 blocks), each 2:1 tall.
    h, w = images["attention"].shape[:2]
    assert w > h
    # A mixer has no attention picture.
    mixer = build("pillars-gfc-m1", **{k: v for k, v in TINY.items() if k not in ("heads", "dim_head")})
    assert "attention" not in explain_frame(mixer, DatasetIndex(root), ts)
    with pytest.raises(KeyError):
        explain_frame(model, DatasetIndex(root), "999999999999999")


@pytest.mark.slow  # ~1.8 s
def test_cli_writes_pngs(tree, ckpt, tmp_path, capsys):
    root, frames = tree
    ts = frames[0][1]
    out = tmp_path / "exp"
    args = ["explain", "--ckpt", str(ckpt), "--data-root", str(root), "--frame", ts, "--out", str(out)]
    assert main([*args, "--query", "40,70"]) == 0
    names = sorted(p.name for p in out.glob("*.png"))
    assert names == [f"explain_{ts}_{k}.png" for k in ("attention", "features", "input")]
    from PIL import Image

    with Image.open(out / f"explain_{ts}_input.png") as img:
        assert img.mode == "RGB" and img.width > img.height  # three panels side by side
    assert main(args) == 2  # pictures exist: not overwritten unless asked
    assert "already exists" in capsys.readouterr().err
    assert main([*args, "--overwrite"]) == 0
    with pytest.raises(SystemExit):
        main([*args, "--query", "200,3"])
