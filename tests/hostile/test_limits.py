"""Limits a hostile or unlucky input runs into: clouds larger than klane's readers
take, image bombs, a FIFO given as the bag, PCD headers numpy cannot build a record for, absurd option values, a
disk too small for the asked tree, more worker processes than work. Each: exit 2 with one line naming the file or
option, no traceback, nothing left behind, memory bounded where that is the point.
"""

from __future__ import annotations

import contextlib
import importlib
import io
import os
import struct
import subprocess
import threading
import tracemalloc
import zlib
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

import klane.workers
from klane.cli import main
from klane.io import read_pcd
from tests.bag.bags import NS, drive, make_jpeg, make_points, write_bag


def refused(capsys, argv: list[str], *names) -> str:
    rc = main(argv)
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.startswith(f"klane {argv[0]}: ")]
    assert rc == 2 and "Traceback" not in err and len(lines) == 1, err
    for name in names:
        assert str(name) in lines[0], lines[0]
    return lines[0]


def traced(fn) -> tuple[object, int]:
    """(fn(), the peak memory traced while it ran); klane's modules are imported first (tracing imports is slow)."""
    import klane.bag
    import klane.sim  # noqa: F401

    tracemalloc.start()
    try:
        return fn(), tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


# ---- item 8: image bombs ----------------------------------------------------------------------------------------


def png_bomb(width: int = 20000, height: int = 20000) -> bytes:
    """A grey PNG header claiming width x height pixels (1.2 GB as RGB), with a few bytes of image data."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\0" * 64)) + chunk(b"IEND", b"")


def grey_jpeg_bomb(width: int = 20000, height: int = 20000) -> bytes:
    """A small grey JPEG whose frame header (SOF0) says width x height."""
    buf = io.BytesIO()
    Image.new("L", (16, 16), 128).save(buf, format="JPEG")
    data = bytearray(buf.getvalue())
    sof = data.index(b"\xff\xc0")
    data[sof + 5 : sof + 9] = struct.pack(">HH", height, width)
    return bytes(data)


@pytest.mark.parametrize("bomb", [png_bomb, grey_jpeg_bomb], ids=["png", "grey jpeg"])
def test_import_of_an_image_bomb_is_one_line_and_leaves_nothing(tmp_path, capsys, bomb):
    events = drive(2, n=500)
    events[2] = ("image", *events[2][1:3], bomb())  # the second frame's image
    bag = write_bag(tmp_path / "d.bag", "ros1", events)
    out = tmp_path / "out"
    line = refused(capsys, ["import-bag", str(bag), str(out), "--conditions", "urban"], bag)
    assert "pixels" in line and "limit of" in line and not out.exists()


@pytest.mark.parametrize("bomb", [png_bomb, grey_jpeg_bomb], ids=["png", "grey jpeg"])
def test_an_image_bomb_is_refused_from_its_header(bomb):
    from types import SimpleNamespace

    from klane.bag.image import COMPRESSED, image_jpeg

    msg = SimpleNamespace(data=np.frombuffer(bomb(), np.uint8), format="png")
    error, peak = traced(lambda: pytest.raises(ValueError, image_jpeg, msg, COMPRESSED, "/cam").value)
    assert str(error).startswith("/cam: CompressedImage") and "pixels" in str(error)
    assert peak < 4 << 20  # nothing decoded (1.2 GB as RGB)


def test_export_raw_of_an_image_bomb_names_the_file(tmp_path, capsys):
    bag = write_bag(tmp_path / "d.bag", "ros1", drive(2, n=500))
    tree = tmp_path / "tree"
    assert main(["import-bag", str(bag), str(tree), "--conditions", "urban"]) == 0
    jpeg = sorted((tree / "train/seq_1/frontal_img").iterdir())[1]
    jpeg.write_bytes(grey_jpeg_bomb())
    capsys.readouterr()
    refused(capsys, ["export-bag", str(tree), str(tmp_path / "x.bag"), "--image-format", "raw"], jpeg, "pixels")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.bag", "tree"]
    assert main(["check", str(tree), "--no-progress"]) == 1  # reported, not a traceback
    out = capsys.readouterr().out
    assert "Traceback" not in out and jpeg.name in out


# ---- item 9: a FIFO for the bag --------------------------------------------------------------------------------


def _returns(argv: list[str], fifo: Path) -> int | None:
    """main(argv) in a thread; its exit code, or None if it still waits after 30 s (then the FIFO is fed EOF)."""
    result = []
    thread = threading.Thread(target=lambda: result.append(main(argv)), daemon=True)
    thread.start()
    thread.join(timeout=30)
    if thread.is_alive():
        with open(fifo, "wb"):  # let the blocked open() return, so the thread ends
            pass
        thread.join(timeout=30)
        return None
    return result[0]


def test_a_fifo_given_as_the_bag_is_refused_at_once(tmp_path, capsys):
    fifo = tmp_path / "drive.bag"
    os.mkfifo(fifo)
    assert _returns(["import-bag", str(fifo), str(tmp_path / "out"), "--conditions", "urban"], fifo) == 2
    err = capsys.readouterr().err
    assert str(fifo) in err and "not a regular file" in err and "Traceback" not in err
    folder = tmp_path / "ros2"
    write_bag(folder, "ros2-mcap", drive(1, n=100))
    storage = next(folder.glob("*.mcap"))
    storage.unlink()
    os.mkfifo(storage)
    assert _returns(["import-bag", str(folder), str(tmp_path / "out"), "--conditions", "urban"], storage) == 2
    assert str(storage) in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


# ---- item 6: the point limit at import ----------------------------------------------------------------------------


def test_import_applies_the_readers_point_limit(tmp_path, capsys):
    bag = write_bag(tmp_path / "d.bag", "ros1", drive(2, n=2000))
    out = tmp_path / "out"
    line = refused(capsys, ["import-bag", str(bag), str(out), "--conditions", "urban", "--max-points", "1999"], bag)
    assert "2000 points, more than --max-points 1999" in line and not out.exists()
    assert main(["import-bag", str(bag), str(out), "--conditions", "urban", "--max-points", "2000"]) == 0


@pytest.mark.slow
def test_a_cloud_over_the_default_limit_is_refused_before_it_is_converted(tmp_path, capsys):
    n = (1 << 20) + 1  # klane check and read_pcd refuse more than 1048576 points by default
    stamp = 100 * NS
    events = [("image", stamp - 1000, stamp - 1000, make_jpeg()), ("cloud", stamp, stamp, make_points(n), n, 1)]
    bag = write_bag(tmp_path / "big.bag", "ros1", events)
    argv = ["import-bag", str(bag), str(tmp_path / "out"), "--conditions", "urban"]
    line, peak = traced(lambda: refused(capsys, argv, bag))
    assert f"{n} points, more than --max-points 1048576" in line and not (tmp_path / "out").exists()
    assert peak < 4 * n * 48  # the message and its decoded copy; no K-Lane points, pcd text or pillars


# ---- item 12: PCD headers ------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "fields, expected",
    [
        ("FIELDS _ _pad0 z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\n", "'_pad0' is reserved"),
        ("FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1000000000000000000\n", "COUNT 1000000000000000000"),
    ],
    ids=["padding name", "huge count"],
)
@pytest.mark.parametrize("points", [0, 1])
def test_pcd_headers_numpy_cannot_build_name_the_file(tmp_path, fields, expected, points):
    path = tmp_path / "pc_000000000000001.pcd"
    head = f"# .PCD v0.7\nVERSION 0.7\n{fields}WIDTH {points}\nHEIGHT 1\nPOINTS {points}\nDATA binary\n"
    path.write_bytes(head.encode() + b"\0" * 12 * points)
    with pytest.raises(ValueError) as info:
        read_pcd(path)
    message = str(info.value)
    assert message.startswith(str(path)) and expected in message, message


# ---- item 13: option values and sizes ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def small_bag(tmp_path_factory):
    return write_bag(tmp_path_factory.mktemp("b") / "d.bag", "ros1", drive(2, n=200))


@pytest.mark.parametrize("value", ["inf", "1e300", "nan", "-1"])
@pytest.mark.parametrize("option", ["--start", "--end"])
def test_absurd_start_and_end_name_the_option(small_bag, tmp_path, capsys, option, value):
    refused(
        capsys,
        ["import-bag", str(small_bag), str(tmp_path / "out"), "--conditions", "urban", option, value],
        f"{option} {float(value)}",
    )
    assert not (tmp_path / "out").exists()


def test_synth_of_a_trillion_frames_is_refused_at_once(tmp_path, capsys):
    _, peak = traced(lambda: refused(capsys, ["synth", str(tmp_path / "sim"), "--frames", str(10**12)], "--frames 10"))
    assert peak < 16 << 20 and not (tmp_path / "sim").exists()


@contextlib.contextmanager
def small_disk(folder: Path, size: str):
    """A tmpfs of ``size`` mounted at ``folder`` (skips where mounting is not permitted)."""
    folder.mkdir()
    argv = ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(folder)]
    if subprocess.run(argv, capture_output=True, check=False).returncode:
        pytest.skip("cannot mount a tmpfs here")
    try:
        yield folder
    finally:
        subprocess.run(["umount", str(folder)], check=False)


def test_synth_that_cannot_fit_on_the_disk_is_refused_before_the_work(tmp_path, capsys, monkeypatch):
    gen = importlib.import_module("klane.sim.generate")  # the module (klane.sim.generate is also the function)
    monkeypatch.setattr(gen, "run_tasks", lambda *a, **k: pytest.fail("frames simulated before the space check"))
    with small_disk(tmp_path / "small", "40m") as small:
        refused(capsys, ["synth", str(small / "sim"), "--frames", "4", "--preset", "small"], small, "--frames 4", "GB")
        assert list(small.iterdir()) == []


@pytest.fixture
def pools(monkeypatch) -> list[int]:
    """The max_workers of every process pool run_tasks starts."""
    started = []
    real = klane.workers.ProcessPoolExecutor

    def recording(*args, max_workers=None, **kwargs):
        started.append(max_workers)
        return real(*args, max_workers=max_workers, **kwargs)

    monkeypatch.setattr(klane.workers, "ProcessPoolExecutor", recording)
    return started


def test_workers_are_capped_at_the_work_and_the_cores(pools):
    assert list(klane.workers.run_tasks(abs, [-1, -2, -3, -4], workers=1000)) == [1, 2, 3, 4]
    expected = min(4, klane.workers.usable_cores())
    assert pools == ([] if expected == 1 else [expected])  # not 1000 processes for 4 items


@pytest.mark.slow
def test_workers_capped_in_synth(tmp_path, pools):
    argv = ["synth", str(tmp_path / "sim"), "--frames", "2", "--preset", "small", "--no-camera", "--workers", "1000"]
    assert main(argv) == 0
    assert all(n <= 2 for n in pools)  # two frames: at most two processes
    assert len(list((tmp_path / "sim").rglob("*.pcd"))) == 2


# ---- also: a full disk during an import names the file; description numbers are ASCII digits ------------------


def test_a_disk_full_during_an_import_names_the_file_and_leaves_nothing(tmp_path, capsys):
    bag = write_bag(tmp_path / "d.bag", "ros1", drive(2, n=500))
    with small_disk(tmp_path / "disk", "4m") as disk:  # the probe and small files fit, an 18.8 MB pillar tensor not
        line = refused(capsys, ["import-bag", str(bag), str(disk / "out"), "--conditions", "urban"], disk / "out")
        assert "No space left on device" in line and ".pickle" in line, line
        assert list(disk.iterdir()) == []


@pytest.mark.parametrize(
    "line", ["٠٠٠٠٠٠٠٠٠٠٠٠٠٠١, 2, urban, occ0", "000000000000001, ٢, urban, occ0", "000000000000001, 2_0, urban, occ0"]
)
def test_description_numbers_are_ascii_digits(line):
    from klane.io.text import parse_test_descriptions

    descs, problems = parse_test_descriptions(line, "description_frames_test.txt")
    assert descs == {} and len(problems) == 1 and "line 1" in problems[0]


def test_sequence_folders_and_sensor_files_take_ascii_digits_only(tmp_path):
    from klane.io.index import SEQ_PATTERN
    from klane.io.sensor import read_sensor

    assert SEQ_PATTERN.match("seq_12") and not SEQ_PATTERN.match("seq_١٢")
    (tmp_path / "sensor.txt").write_text("points_per_frame: ١٣١٠٧٢\ncamera: 1920x1200\n", encoding="utf-8")
    with pytest.raises(ValueError, match="points_per_frame"):
        read_sensor(tmp_path)
