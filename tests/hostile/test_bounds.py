"""Reads bounded before they allocate: a checkpoint zip whose members declare far more than the file holds (a
deflated 512 MiB of zeros in a ~0.5 MB file) and a prediction npz whose array header declares 1 GiB are refused
from the zip's directory and the npy header, before anything is inflated (docs/robustness.md)."""

from __future__ import annotations

import io
import zipfile
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from klane.app.predict import checkpoint_predictor
from klane.cli import main
from klane.errors import CheckpointError
from klane.io.prediction import read_prediction, write_prediction
from tests.hostile.test_checkpoints import _commands


def _deflated_zeros(zf: zipfile.ZipFile, name: str, mib: int) -> None:
    chunk = bytes(1 << 20)
    info = zipfile.ZipInfo(name)
    info.compress_type = zipfile.ZIP_DEFLATED
    with zf.open(info, "w", force_zip64=True) as f:
        for _ in range(mib):
            f.write(chunk)


@pytest.fixture(scope="module")
def bomb(tmp_path_factory) -> Path:
    """A klane checkpoint whose weight storage is 512 MiB of zeros, deflated: a 0.5 MB file."""
    buf = io.BytesIO()
    torch.save(
        {
            "format": "klane-ckpt-1",
            "model": {"w": torch.zeros(4)},
            "epoch": 0,
            "config": {"model": {"name": "pillars-gfc-t3"}},
        },
        buf,
    )
    path = tmp_path_factory.mktemp("bomb") / "bomb.pt"
    with zipfile.ZipFile(buf) as src, zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED, compresslevel=6) as out:
        for info in src.infolist():
            if info.filename.endswith("/data/0"):
                _deflated_zeros(out, info.filename, 512)
            else:
                out.writestr(info.filename, src.read(info))
    assert path.stat().st_size < 1 << 20
    return path


@pytest.fixture
def no_torch_load(monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError("torch.load was called on a file that should be refused before it")

    monkeypatch.setattr(torch, "load", refuse)


@pytest.mark.slow  # ~1.5 s to deflate the bomb once
@pytest.mark.parametrize("command", ["eval", "export", "convert-official"])
def test_a_zip_bomb_checkpoint_is_refused_before_inflating(snapshot, tmp_path, capsys, bomb, no_torch_load, command):
    work = tmp_path / "work"
    work.mkdir()
    args = _commands(bomb, work)[command]
    before = snapshot(tmp_path)
    assert main(args) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and str(bomb) in err and "refused" in err, err
    assert "declare 536,87" in err and "Traceback" not in err
    assert snapshot(tmp_path) == before


@pytest.mark.slow  # shares the bomb above
def test_the_app_model_list_refuses_it_too(bomb, no_torch_load):
    with pytest.raises(CheckpointError, match="declare 536,87"):
        checkpoint_predictor(bomb)


def _npz_declaring(path: Path, shape: tuple[int, ...], data_bytes: int) -> Path:
    """An npz whose conf.npy header declares ``shape`` float32 but holds ``data_bytes`` of zeros (deflated)."""
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(header, {"descr": "<f4", "fortran_order": False, "shape": shape})
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        with zf.open("conf.npy", "w") as f:
            f.write(header.getvalue())
            for _ in range(data_bytes >> 20):
                f.write(bytes(1 << 20))
        zf.writestr("cls.npy", _npy(np.zeros((144, 144), np.uint8)))
    return path


def _npy(array: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, array)
    return buf.getvalue()


def test_a_prediction_declaring_a_huge_array_is_refused_before_reading(tmp_path, monkeypatch):
    path = _npz_declaring(tmp_path / "000000000000001.npz", (16384, 16384), 0)  # the header alone: 128 bytes
    allocated = []
    real_empty = np.ndarray

    monkeypatch.setattr(np.lib.format, "read_array", lambda *a, **k: allocated.append(a) or real_empty(0))
    with pytest.raises(ValueError, match=r"conf is float32 \(16384, 16384\) \(its npy header\)") as info:
        read_prediction(path)
    assert str(path) in str(info.value) and not allocated


def test_a_prediction_member_declaring_more_bytes_than_its_array_is_refused(tmp_path):
    path = tmp_path / "p.npz"
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("conf.npy", _npy(np.zeros((144, 144), np.float32)) + bytes(8 << 20))
        zf.writestr("cls.npy", _npy(np.zeros((144, 144), np.uint8)))
    with pytest.raises(ValueError, match=r"conf\.npy declares 8,471,\d{3} bytes, expected 83,072"):
        read_prediction(path)


def test_members_a_prediction_does_not_hold_are_not_read(tmp_path, monkeypatch):
    path = tmp_path / "p.npz"
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("conf.npy", _npy(np.zeros((144, 144), np.float32)))
        zf.writestr("cls.npy", _npy(np.zeros((144, 144), np.uint8)))
        zf.writestr("extra.npy", bytes(8 << 20))  # not an array at all: never opened
    assert set(read_prediction(path)) == {"conf", "cls"}


def test_an_ordinary_prediction_still_reads(tmp_path):
    conf = np.random.default_rng(0).random((144, 144), dtype=np.float32)
    cls = np.full((144, 144), 255, np.uint8)
    logits = np.zeros((7, 144, 144), np.float32)
    path = write_prediction(tmp_path / "p.npz", conf, cls, logits)
    back = read_prediction(path)
    assert np.array_equal(back["conf"], conf) and back["cls_logits"].shape == (7, 144, 144)


@pytest.mark.parametrize("fmt", ["ros1", "ros2-mcap"])
@pytest.mark.parametrize("frame_id", ["", "a", "os", "os_", "os_sensor", "lidar_top_1"])
def test_a_clouds_declared_size_is_read_without_decoding(tmp_path, fmt, frame_id):
    pytest.importorskip("rosbags")
    from klane.bag import BagWriter
    from klane.bag.reader import declared_cloud_points

    with BagWriter(tmp_path / ("b.bag" if fmt == "ros1" else "b"), fmt) as bag:
        msg = bag.cloud(5, bytes(7 * 3 * 16), [("x", 0, 7)], width=7, height=3, point_step=16, frame_id=frame_id)
        raw = (
            bag.typestore.serialize_ros1(msg, msg.__msgtype__)
            if fmt == "ros1"
            else bag.typestore.serialize_cdr(msg, msg.__msgtype__)
        )
    assert declared_cloud_points(raw, "ros1" if fmt == "ros1" else "ros2") == 21
    assert declared_cloud_points(raw[:10], "ros1" if fmt == "ros1" else "ros2") is None


@pytest.mark.slow  # ~0.6 s
@pytest.mark.parametrize("fmt", ["ros1", "ros2-sqlite3"])
def test_import_bag_refuses_a_cloud_over_the_limit_before_decoding_it(tmp_path, capsys, monkeypatch, fmt):
    pytest.importorskip("rosbags")
    from klane.bag.reader import BagSource
    from tests.bag.bags import NS, SUFFIX, make_points, write_bag

    bag = write_bag(
        tmp_path / SUFFIX[fmt], fmt, [("cloud", 100 * NS, 100 * NS, make_points(2000), 2000, 1)], camera_topic=None
    )
    decoded = []
    real = BagSource.decode
    monkeypatch.setattr(BagSource, "decode", lambda self, raw, *a: decoded.append(a) or real(self, raw, *a))
    assert (
        main(
            [
                "import-bag",
                str(bag),
                str(tmp_path / "out"),
                "--conditions",
                "urban",
                "--no-camera",
                "--max-points",
                "1000",
            ]
        )
        == 2
    )
    err = capsys.readouterr().err
    assert "has 2000 points, more than --max-points 1000" in err and not decoded, err
