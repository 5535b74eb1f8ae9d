"""Hostile input to the dataset format layer: crafted, truncated, empty and bombed files under `klane check`.

One tree holds every case, each in a frame (or sequence, or root file) of its own, and `klane check` runs on
it once per depth, as a user runs it: a subprocess. For each case: exit status 1 (documented: broken tree),
a one-line reason naming the file, no traceback, the marker a code-running pickle would create never created,
and every file of the tree byte-identical afterwards. Peak memory is measured in subprocesses.
"""

from __future__ import annotations

import json
import os
import pickle
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from klane.io import (
    Calibration,
    TestDescription,
    frame_paths,
    make_sequence_dirs,
    write_calib,
    write_description,
    write_label,
    write_pcd,
    write_pillars,
    write_test_descriptions,
)
from klane.io.check import check_tree

N = 131072
CALIB = Calibration(1000.0, 1000.0, 960.0, 600.0, 0.0, 2.0, -1.0, 0.1, 0.0, -0.2)
DEPTHS = ("--quick", "", "--deep")


def ts_of(k: int) -> str:
    return f"{k:06d}{k:09d}"


def label() -> np.ndarray:
    lab = np.full((144, 150), 255, np.uint8)
    lab[:, 144:] = np.arange(6, dtype=np.uint8)
    lab[10:120, 60] = 2
    lab[10:120, 146] = 255
    return lab


def points(nan: bool = False) -> dict[str, np.ndarray]:
    cols = {k: np.zeros(N, np.float32) for k in ("x", "y", "z", "intensity")}
    cols["x"][:1000] = np.linspace(1, 40, 1000)
    cols["reflectivity"] = np.zeros(N, np.uint16)
    if nan:
        cols["y"][17] = np.nan
    return cols


def compressed_bomb(n: int) -> bytes:
    """A binary_compressed pcd claiming ``n`` 18-byte points of zeros: about 1/88 of that in LZF back references."""
    raw = 18 * n
    count, rest = divmod(raw - 1, 264)
    stream = b"\x00\x00" + b"\xe0\xff\x00" * count + (bytes([rest - 1]) + b"\x00" * rest if rest else b"")
    header = (
        "# .PCD v0.7\nVERSION 0.7\nFIELDS x y z intensity reflectivity\nSIZE 4 4 4 4 2\nTYPE F F F F U\n"
        f"COUNT 1 1 1 1 1\nWIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA binary_compressed\n"
    )
    return header.encode() + struct.pack("<II", len(stream), raw) + stream


def wide_header() -> bytes:
    """A frame's point count, but one field of 40000 values: 21 GB of point data for 3 header lines."""
    return (
        "# .PCD v0.7\nVERSION 0.7\nFIELDS x y z intensity reflectivity\nSIZE 4 4 4 4 2\nTYPE F F F F U\n"
        f"COUNT 1 1 1 40000 1\nWIDTH {N}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {N}\nDATA binary\n"
    ).encode()


class _RunsCode:
    """Unpickling this calls os.system (a crafted pickle): a restricted unpickler must refuse it."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def _short_str(text: str) -> bytes:
    data = text.encode()
    return b"\x8c" + bytes([len(data)]) + data


def dotted_eval_pickle(marker: Path) -> bytes:
    """numpy.dtypes + '__builtins__.get' -> eval -> touch the marker (protocol 4 resolves dotted names)."""
    code = f"__import__('pathlib').Path({str(marker)!r}).touch()"
    return (
        b"\x80\x04"
        + _short_str("numpy.dtypes")
        + _short_str("__builtins__.get")
        + b"\x93"
        + _short_str("eval")
        + b"\x85R"
        + _short_str(code)
        + b"\x85R."
    )


def cut(data: bytes, fraction: float = 0.5) -> bytes:
    return data[: int(len(data) * fraction)]


# case -> (ts number, kind, how its file is made from the valid bytes, a fragment of the expected reason
# at default depth). Frames 1..3 are valid (2 and 3 are test frames with pillar tensors).
def frame_cases(marker: Path) -> dict[str, tuple[int, str, object, str]]:
    evil = pickle.dumps(_RunsCode(marker), protocol=4)
    return {
        "pc header cut": (10, "pc", lambda b: b[:60], "no DATA line"),
        "pc body cut (binary)": (11, "pc", cut, "expected 131072 points"),
        "pc body cut (ascii)": (12, "pc", lambda b: cut(b, 0.7), "expected 131072 points"),
        "pc body cut (compressed)": (13, "pc", lambda b: cut(b, 0.9), "binary_compressed"),
        "pc empty": (14, "pc", lambda b: b"", "empty file"),
        "pc is text": (15, "pc", lambda b: b"these are my notes\nnot a point cloud\n", "unknown key 'THESE'"),
        "pc compressed bomb": (16, "pc", lambda b: compressed_bomb(20_000_000), "more than the limit of 1048576"),
        "pc wide bomb": (17, "pc", lambda b: wide_header(), "bytes of point data"),
        "pc NaN": (18, "pc", None, None),  # deep only
        "label cut": (20, "label", cut, "truncated or corrupt"),
        "label empty": (21, "label", lambda b: b"", "empty file"),
        "label runs os.system": (22, "label", lambda b: evil, "references posix.system"),
        "label reaches eval": (23, "label", lambda b: dotted_eval_pickle(marker), "numpy.dtypes.__builtins__.get"),
        "label is text": (24, "label", lambda b: b"not a pickle\n", "not a valid pickle"),
        "pillars cut": (30, "bev_tensor", lambda b: cut(b, 0.6), "truncated or corrupt"),
        "pillars empty": (31, "bev_tensor", lambda b: b"", "empty file"),
        "pillars pair runs code": (32, "bev_tensor", lambda b: pickle.dumps((np.zeros(3), _RunsCode(marker))), "posix"),
        "pillars memory bomb": (
            33,
            "bev_tensor",
            lambda b: b"\x80\x04\x8e" + (1 << 62).to_bytes(8, "little") + b".",
            "memory",
        ),
        "bev_image cut": (40, "bev_image", cut, "truncated or corrupt"),
        "bev_image_label empty": (41, "bev_image_label", lambda b: b"", "empty file"),
        "jpeg cut": (50, "frontal_img", lambda b: cut(b, 0.8), "truncated"),
        "jpeg empty": (51, "frontal_img", lambda b: b"", "empty file"),
        "jpeg is text": (52, "frontal_img", lambda b: b"GIF? no.\n", "not a readable image"),
    }


def _valid_bytes(kind: str, tmp: Path, ascii_pc: bool = False) -> bytes:
    target = tmp / f"valid_{kind}_{ascii_pc}"
    if target.exists():
        return target.read_bytes()
    if kind == "pc":
        write_pcd(target, points(), data="ascii" if ascii_pc else "binary")
    elif kind == "label":
        write_label(target, label())
    elif kind == "bev_tensor":
        write_pillars(target, np.zeros((20736, 32, 7), np.float32), np.zeros((20736, 3), np.int32))
    elif kind in ("bev_image", "bev_image_label"):
        target.write_bytes(pickle.dumps(np.zeros((1152, 576, 3), np.uint8), protocol=4))
    else:
        Image.new("RGB", (1920, 1200), (90, 120, 30)).save(target, format="JPEG", quality=60)
    return target.read_bytes()


def build_tree(root: Path, marker: Path, scratch: Path) -> dict[str, Path]:
    """The hostile tree; returns {case: the file it concerns}."""
    for seq in ("seq_1", "seq_2", "seq_3"):
        make_sequence_dirs(root, seq)
        write_description(root / "train" / seq / "description.txt", ["urban", "daylight"])
        write_calib(root / "train" / seq / "calib_seq.txt", CALIB)
    compressed_pc = scratch / "c.pcd"
    write_pcd(compressed_pc, points(), data="binary_compressed")
    descs = []
    for k, split in ((1, "train"), (2, "test"), (3, "test")):
        paths = frame_paths(root, "seq_1", ts_of(k), split)
        write_pcd(paths["pc"], points(), data="binary_compressed")
        write_label(paths["label"], label())
        if split == "test":
            paths["bev_tensor"].write_bytes(_valid_bytes("bev_tensor", scratch))
            descs.append(TestDescription(ts_of(k), 2, ("urban", "daylight", "occ0")))
    write_test_descriptions(root / "description_frames_test.txt", descs)
    where = {}
    for case, (k, kind, make, _) in frame_cases(marker).items():
        paths = frame_paths(root, "seq_2", ts_of(k), "train")
        paths["pc"].write_bytes(compressed_pc.read_bytes())
        write_label(paths["label"], label())
        if kind == "pc" and make is None:
            write_pcd(paths["pc"], points(nan=True), data="binary")
        elif kind == "pc":
            data = "ascii" if "ascii" in case else "compressed" if "compressed)" in case else "binary"
            valid = compressed_pc.read_bytes() if data == "compressed" else _valid_bytes("pc", scratch, data == "ascii")
            paths["pc"].write_bytes(make(valid))
        else:
            paths[kind].write_bytes(make(_valid_bytes(kind, scratch)))
        where[case] = paths[kind]
    # Root and sequence text files: cut, empty; the last description line cut inside a word.
    seq3 = root / "train/seq_3"
    where["description.txt cut"] = seq3 / "description.txt"
    where["description.txt cut"].write_bytes(b"urban,dayl")
    where["calib_seq.txt cut"] = seq3 / "calib_seq.txt"
    where["calib_seq.txt cut"].write_bytes(where["calib_seq.txt cut"].read_bytes()[:25])
    where["calib_seq.txt empty"] = root / "train/seq_2/calib_seq.txt"
    where["calib_seq.txt empty"].write_bytes(b"")
    desc = root / "description_frames_test.txt"
    desc.write_bytes(desc.read_bytes()[:-10])  # "..., urban, dayl": the second test frame's line
    where["description_frames_test.txt cut"] = desc
    return where


EXPECTED_TREE = {
    "description.txt cut": "unknown condition word(s) 'dayl'",
    "calib_seq.txt cut": "expected 10 calibration values",
    "calib_seq.txt empty": "found 0",
    "description_frames_test.txt cut": "line 2: unknown condition word(s) 'dayl'",
}


def run_check(root: Path, *args: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "klane", "check", str(root), "--no-progress", *[a for a in args if a]]
    return subprocess.run(cmd, check=False, capture_output=True, text=True, timeout=600)


@pytest.fixture(scope="module")
def hostile(snapshot, tmp_path_factory):
    base = tmp_path_factory.mktemp("hostile_io")
    marker = base / "marker"
    root = base / "KLane"
    where = build_tree(root, marker, base)
    before = snapshot(root)
    runs = {}
    for depth in DEPTHS:
        report = base / f"report{depth}.json"
        runs[depth] = (run_check(root, depth, "--json", str(report)), json.loads(report.read_text()))
    return root, marker, where, before, runs


@pytest.mark.slow  # ~3.2 s
@pytest.mark.parametrize("depth", DEPTHS)
def test_check_exits_1_without_traceback_and_touches_nothing(snapshot, hostile, depth):
    root, marker, _, before, runs = hostile
    proc, report = runs[depth]
    assert proc.returncode == 1, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert "Traceback" not in proc.stdout + proc.stderr
    assert proc.stdout.rstrip().endswith("BROKEN: see above")
    assert not marker.exists(), "a crafted pickle ran code"
    assert snapshot(root) == before
    reasons = [r for f in report["broken_frames"] for r in f["problems"]] + report["tree_problems"]
    assert all("\n" not in r for r in reasons)
    # The valid frames stay clean: no reason bleeds from one frame into another.
    assert not [f for f in report["broken_frames"] if f["ts"] in (ts_of(1), ts_of(2))]


@pytest.mark.slow  # ~3.1 s
@pytest.mark.parametrize("depth", DEPTHS)
@pytest.mark.parametrize("case", list(frame_cases(Path("marker"))))
def test_each_case_one_line_naming_the_file(hostile, depth, case):
    root, marker, where, _, runs = hostile
    k, kind, _, fragment = frame_cases(marker)[case]
    proc, _ = runs[depth]
    rel = str(where[case].relative_to(root))
    lines = [line for line in proc.stdout.splitlines() if ts_of(k) in line]
    if case == "pc NaN" and depth != "--deep":  # values are parsed at --deep only
        assert not lines
        return
    assert any(f"{kind}: {rel}" in line for line in lines), (case, lines)
    if depth == "--quick" and kind in ("bev_tensor", "bev_image", "bev_image_label"):
        fragment = "" if "empty" in case else "pickle"  # quick checks size and end bytes, not contents
    if case == "pc NaN":
        fragment = "NaN or infinite x, y or z"
    if depth == "--quick" and case in ("pc body cut (ascii)", "pc body cut (compressed)"):
        fragment = "data line" if "ascii" in case else "sizes inconsistent"
    assert any(fragment in line for line in lines), (case, lines)


@pytest.mark.parametrize("depth", DEPTHS)
@pytest.mark.parametrize("case", list(EXPECTED_TREE))
def test_text_file_cases(hostile, depth, case):
    root, _, where, _, runs = hostile
    proc, _ = runs[depth]
    rel = str(where[case].relative_to(root))
    assert any(rel in line and EXPECTED_TREE[case] in line for line in proc.stdout.splitlines()), case
    if case.startswith("description_frames_test"):
        assert f"{ts_of(3)}  its line in description_frames_test.txt is invalid" in proc.stdout


@pytest.mark.slow  # ~2.6 s
@pytest.mark.parametrize(
    "name, content, fragment",
    [
        ("description_frames_test.txt", b"", "test label has no line in description_frames_test.txt"),
        ("klane-manifest.json", b"", "klane-manifest.json: not a klane manifest"),
        ("klane-manifest.json", b'{"format": "klane-manifest-1", "writer": "klane sy', "not a klane manifest"),
    ],
)
def test_empty_or_cut_root_files(snapshot, tmp_path, name, content, fragment):
    root = tmp_path / "KLane"
    paths = frame_paths(root, "seq_1", ts_of(1), "test")
    make_sequence_dirs(root, "seq_1")
    write_description(root / "train/seq_1/description.txt", ["highway", "night"])
    write_calib(root / "train/seq_1/calib_seq.txt", CALIB)
    write_pcd(paths["pc"], points(), data="binary_compressed")
    write_label(paths["label"], label())
    paths["bev_tensor"].write_bytes(_valid_bytes("bev_tensor", tmp_path))
    write_test_descriptions(root / "description_frames_test.txt", [TestDescription(ts_of(1), 1, ("night", "occ0"))])
    assert check_tree(root, depth="quick").ok
    (root / name).write_bytes(content)
    before = snapshot(root)
    proc = run_check(root, "--quick")
    assert proc.returncode == 1 and "Traceback" not in proc.stdout + proc.stderr
    assert fragment in proc.stdout
    assert snapshot(root) == before


@pytest.mark.slow  # ~1.4 s
def test_bad_root_exits_2_with_one_line(tmp_path):
    afile = tmp_path / "KLane.tar"
    afile.write_bytes(b"not a folder")
    for root in (tmp_path / "absent", afile):
        proc = run_check(root)
        assert proc.returncode == 2 and proc.stdout == ""
        assert proc.stderr.count("\n") == 1 and str(root) in proc.stderr and "Traceback" not in proc.stderr


MEMORY_PROBE = """
import resource, sys
from klane.io import read_pcd
from klane.io.check import check_tree
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
if sys.argv[1] == "read":
    try:
        read_pcd(sys.argv[2])
    except ValueError as exc:
        print("refused:", exc, file=sys.stderr)
else:
    check_tree(sys.argv[2], depth="deep")
print((resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before) // 1024)
"""


def peak_mb(what: str, path: Path) -> int:
    cmd = [sys.executable, "-c", MEMORY_PROBE, what, str(path)]
    proc = subprocess.run(cmd, check=False, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    return int(proc.stdout)


@pytest.mark.slow  # ~0.7 s
def test_bomb_memory_stays_bounded(hostile, tmp_path):
    root, *_ = hostile
    # The case that was reported: a 9 MB binary_compressed file claiming 20M points made `check --deep` use 872 MB.
    bomb = tmp_path / "bomb.pcd"
    bomb.write_bytes(compressed_bomb(40_000_000))
    assert bomb.stat().st_size < 9 << 20
    assert peak_mb("read", bomb) < 16
    # The whole hostile tree at --deep: its largest real file is an 18.6 MB pillar tensor.
    assert peak_mb("check", root) < 100
