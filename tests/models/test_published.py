"""The published checkpoints: each with its exact file name in the model zoo, and which one a file is."""

from __future__ import annotations

import dataclasses
import hashlib
from pathlib import Path

import pytest
import torch

from klane.cli import main
from klane.models import published
from tests.models.reference import random_official_state, read_key_list

DATA = Path(__file__).parent / "data"
SEG = read_key_list(DATA / "official-proj28-gfc-t3-seg.keys.txt")
ROW = read_key_list(DATA / "official-proj28-gfc-t3-rowref.keys.txt")
README = Path(__file__).resolve().parents[2] / "README.md"
BUILDS = pytest.mark.slow  # builds the full-size networks on the meta device (~6 s the first time in a process)


def _shapes(keys) -> dict:
    """A state dict of the layout's shapes without their values (meta tensors: recognition reads shapes only)."""
    return {k: torch.empty(shape, dtype=getattr(torch, dtype), device="meta") for k, shape, dtype in keys}


@pytest.fixture
def some_file(tmp_path):
    path = tmp_path / "downloaded.pth"
    path.write_bytes(b"the bytes whose hash is printed")
    return path


@BUILDS
def test_each_layout_is_recognised_and_its_bytes_are_said_unverified(some_file):
    seg = published.recognise(some_file, _shapes(SEG))
    assert seg.checkpoint.file == "Proj28_GFC-T3_Seg_82_11.pth" and seg.checkpoint.name == "proj28-gfc-t3"
    assert seg.sha256 == hashlib.sha256(some_file.read_bytes()).hexdigest() and seg.size == some_file.stat().st_size
    assert seg.bytes_match is None and "unverified" in seg.render()
    row = published.recognise(some_file, _shapes(ROW))
    assert row.checkpoint.file == "Proj28_GFC-T3_RowRef_82_73.pth" and row.checkpoint.name == "proj28-gfc-t3-rowref"


@BUILDS
def test_a_file_of_neither_layout_is_none_of_them(some_file):
    state = _shapes(SEG)
    state["heads.class_predictor.1.weight"] = torch.empty(3, 3, device="meta")  # one shape off
    found = published.recognise(some_file, state)
    assert found.checkpoint is None
    text = found.render()
    assert "none of the published checkpoints" in text and "heads.class_predictor.1.weight" in text
    assert "Proj28_GFC-T3_Seg_82_11.pth" in text and "Proj28_GFC-T3_RowRef_82_73.pth" in text


@BUILDS
def test_recorded_size_and_hash_are_checked(some_file, monkeypatch):
    size, sha = published.file_digest(some_file)
    seg = published.PUBLISHED[0]
    monkeypatch.setattr(published, "PUBLISHED", (dataclasses.replace(seg, size=size, sha256=sha),))
    assert published.recognise(some_file, _shapes(SEG)).bytes_match is True
    monkeypatch.setattr(published, "PUBLISHED", (dataclasses.replace(seg, size=size, sha256="0" * 64),))
    edited = published.recognise(some_file, _shapes(SEG))
    assert edited.bytes_match is False and "NOT the published bytes" in edited.render()


def test_the_model_zoo_names_each_published_file():
    readme = README.read_text(encoding="utf-8")
    for checkpoint in published.PUBLISHED:
        assert f"`{checkpoint.file}`" in readme, checkpoint.file
    assert "lldn_gfc.pth" not in readme


@pytest.mark.slow  # ~3 s: a full-size RowRef file
def test_convert_official_picks_the_network_from_the_layout(tmp_path, capsys):
    src, dst = tmp_path / "model.pth", tmp_path / "rowref.pt"
    torch.save({"net": {"module." + k: v for k, v in random_official_state(ROW, seed=5).items()}}, src)
    assert main(["convert-official", str(src), str(dst)]) == 0  # no --name: the layout says RowRef
    out = capsys.readouterr().out
    assert "Proj28_GFC-T3_RowRef_82_73.pth" in out and "SHA-256" in out and "proj28-gfc-t3-rowref" in out
    ckpt = torch.load(dst, weights_only=True)
    assert ckpt["config"]["source"]["sha256"] == hashlib.sha256(src.read_bytes()).hexdigest()
    assert ckpt["config"]["source"]["published"] == "Proj28_GFC-T3_RowRef_82_73.pth"
    assert main(["convert-official", str(src), str(tmp_path / "x.pt"), "--name", "proj28-gfc-t3"]) == 2
    assert "--name proj28-gfc-t3-rowref" in capsys.readouterr().err  # the wrong --name is told which it is
