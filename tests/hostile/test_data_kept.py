"""Data lost or wrong, found by a hostile campaign: a kill that leaves a staging folder holding only its marker's
temp file, 16-bit grey camera images, outputs that are devices or links to them, line separators the text
readers and writers disagreed on."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest

from klane.cli import main
from tests.hostile.test_cli import _refused


@pytest.mark.slow  # ~0.8 s
def test_a_rerun_removes_the_staging_folder_a_kill_left_before_its_marker(sim_tree, tmp_path, capsys):
    """SIGKILL between creating OUT/.klane-eval-new and renaming its marker in leaves only the marker's temp:
    the rerun recognises it as its own and goes on; anything else there is still refused."""
    out = tmp_path / "ev"
    args = ["eval", "--model", "heuristic", "--data-root", str(sim_tree), "--out", str(out), "--overwrite"]
    assert main(args) == 0
    staging = out / ".klane-eval-new"
    staging.mkdir()
    mark = {"writer": "klane eval 0.3.0", "phase": "building", "parts": ["predictions"], "created": []}
    (staging / "..klane-staging.json.k2v_9q0a.tmp").write_text(json.dumps(mark) + "\n")
    assert main(args) == 0
    assert not staging.exists() and json.loads((out / "metrics.json").read_text())["frames"] == 3
    staging.mkdir()
    (staging / "..klane-staging.json.k2v_9q0a.tmp").write_text("{}\n")
    (staging / "notes.txt").write_text("mine\n")
    capsys.readouterr()
    _refused(capsys, args, staging)
    assert (staging / "notes.txt").read_text() == "mine\n"


def _grey16_png(value: int) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.full((6, 8), value, np.uint16)).save(buf, format="PNG")
    return buf.getvalue()


def test_a_16_bit_grey_png_is_scaled_like_raw_mono16():
    from types import SimpleNamespace

    from PIL import Image

    from klane.bag.image import COMPRESSED, RAW, image_jpeg

    png = _grey16_png(0x8040)
    assert Image.open(io.BytesIO(png)).mode.startswith("I")  # what Pillow makes of it
    data, size = image_jpeg(SimpleNamespace(format="png", data=np.frombuffer(png, np.uint8)), COMPRESSED, "/cam")
    grey = np.asarray(Image.open(io.BytesIO(data)).convert("RGB"), np.int16)
    assert size == (8, 6) and np.abs(grey - 0x80).max() < 4  # was 255: white
    raw = SimpleNamespace(
        height=6,
        width=8,
        encoding="mono16",
        is_bigendian=False,
        step=16,
        data=np.full((6, 8), 0x8040, "<u2").view(np.uint8).reshape(-1),
    )
    same, _ = image_jpeg(raw, RAW, "/cam")
    assert np.abs(np.asarray(Image.open(io.BytesIO(same)).convert("RGB"), np.int16) - grey).max() < 4


# Characters str.splitlines breaks at that Python's text mode, the published loaders and bytes.splitlines do not.
SEPARATORS = ["\f", "\v", "\x1c", "\x1d", "\x1e", "\x85", "\u2028", "\u2029"]


@pytest.mark.parametrize("sep", SEPARATORS, ids=[f"U+{ord(c):04X}" for c in SEPARATORS])
def test_a_line_separator_inside_a_line_is_one_line_for_reader_and_writer(tmp_path, sep):
    from klane.io.text import TestDescription, parse_test_descriptions, update_test_description

    path = tmp_path / "description_frames_test.txt"
    a, b = "000001000000001, 4, daylight, highway, occ0", "000001000000002, 3, night, urban, occ1"
    path.write_bytes(f"{a}{sep}{b}\n".encode())
    descs, problems = parse_test_descriptions(path.read_bytes().decode(), path)
    assert "000001000000002" not in descs and len(problems) == 1 and "line 1" in problems[0]  # one bad line
    update_test_description(path, TestDescription("000001000000002", 2, ("night", "highway", "occ2")))
    descs, problems = parse_test_descriptions(path.read_bytes().decode(), path)
    assert descs["000001000000002"].conditions == ("night", "highway", "occ2")  # the edit is what is read back
    assert len(problems) == 1 and "line 1" in problems[0] and "already described" not in problems[0]


@pytest.mark.slow  # ~0.6 s
def test_check_names_a_form_feed_between_two_description_lines(tmp_path, capsys):
    from tests.io.conftest import make_mini_tree

    root = make_mini_tree(tmp_path / "KLane", np.random.default_rng(0))
    path = root / "description_frames_test.txt"
    text = path.read_text()
    assert text.count("\n") >= 1
    path.write_text(text.replace("\n", "\f", 1))
    assert main(["check", str(root)]) == 1
    out = capsys.readouterr().out
    assert "description_frames_test.txt: line 1: unknown condition word" in out, out


@pytest.fixture
def stdout_pipe():
    """What /proc/self/fd/1 is when klane's output is piped (under pytest fd 1 is a capture file)."""
    import os

    read, write = os.pipe()
    yield f"/proc/self/fd/{write}"
    os.close(read)
    os.close(write)


def _node(tmp_path, kind: str, stdout: str = "/proc/self/fd/1"):
    import os
    import stat

    path = tmp_path / f"out-{kind}.json"
    if kind == "fifo":
        os.mkfifo(path)
    elif kind == "link to stdout":
        path.symlink_to(stdout)
    else:
        try:
            os.mknod(path, stat.S_IFCHR | 0o666, os.makedev(1, 3))  # what /dev/null is
        except PermissionError:
            pytest.skip("mknod is not permitted here")
    return path


def _same_node(path, before) -> bool:
    import os

    return os.lstat(path).st_mode == before.st_mode and os.lstat(path).st_ino == before.st_ino


@pytest.mark.parametrize("kind", ["fifo", "link to stdout", "device"])
def test_overwrite_never_renames_a_temp_over_a_device_or_a_link_to_one(sim_tree, tmp_path, capsys, stdout_pipe, kind):
    import os

    target = _node(tmp_path, kind, stdout_pipe)
    before = os.lstat(target)
    preds = tmp_path / "pred"
    preds.mkdir()
    line = _refused(
        capsys,
        [
            "evaluate",
            "--data-root",
            str(sim_tree),
            "--pred-dir",
            str(preds),
            "--allow-missing",
            "--json",
            str(target),
            "--overwrite",
        ],
        target,
    )
    assert "not a file" in line and "--json" in line
    assert _same_node(target, before)


@pytest.mark.slow  # ~0.6 s
def test_eval_overwrite_refuses_a_part_that_is_a_link_to_stdout(sim_tree, tmp_path, capsys, stdout_pipe):
    import os

    out = tmp_path / "ev"
    args = ["eval", "--model", "heuristic", "--data-root", str(sim_tree), "--out", str(out), "--overwrite"]
    assert main(args) == 0
    (out / "table.md").unlink()
    (out / "table.md").symlink_to(stdout_pipe)
    before = os.lstat(out / "table.md")
    capsys.readouterr()
    _refused(capsys, args, out / "table.md")
    assert _same_node(out / "table.md", before)


def test_atomic_writes_refuse_a_device_too(tmp_path):
    from klane.atomic import atomic_write_bytes

    target = _node(tmp_path, "fifo")
    with pytest.raises(ValueError, match="a FIFO, not a file"):
        atomic_write_bytes(target, b"x", overwrite=True)
    (tmp_path / "file").write_bytes(b"old")
    (tmp_path / "link").symlink_to("file")
    atomic_write_bytes(tmp_path / "link", b"new", overwrite=True)  # a link to a file: replaced as before
    assert (tmp_path / "link").read_bytes() == b"new"
