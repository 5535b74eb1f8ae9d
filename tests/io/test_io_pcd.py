"""PCD reader/writer: round trips, PCL's ASCII layout, binary_compressed, every documented error."""

from __future__ import annotations

import struct
import subprocess
import sys

import numpy as np
import pytest

from klane.io import check_pcd_quick, read_pcd, read_pcd_header, write_pcd
from klane.io.lzf import lzf_compress, lzf_decompress

HEADER = (
    "# .PCD v0.7 - Point Cloud Data file format\n"
    "VERSION 0.7\n"
    "FIELDS x y z intensity reflectivity\n"
    "SIZE 4 4 4 4 2\n"
    "TYPE F F F F U\n"
    "COUNT 1 1 1 1 1\n"
    "WIDTH {n}\n"
    "HEIGHT 1\n"
    "VIEWPOINT 0 0 0 1 0 0 0\n"
    "POINTS {n}\n"
    "DATA ascii\n"
)


def make_points(rng, n=1000):
    pts = {
        "x": (rng.normal(size=n) * 10).astype(np.float32),
        "y": (rng.normal(size=n) * 5).astype(np.float32),
        "z": rng.normal(size=n).astype(np.float32),
        "intensity": (rng.random(n) * 200).astype(np.float32),
        "reflectivity": rng.integers(0, 65536, n).astype(np.uint16),
    }
    pts["x"][:50] = pts["y"][:50] = pts["z"][:50] = 0  # no-return points
    return pts


def test_ascii_layout_matches_pcl(tmp_path):
    pts = {
        "x": np.array([0.0, 1.5, -12.345678], np.float32),
        "y": np.array([0.0, 1e-5, 100.0], np.float32),
        "z": np.array([0.0, -1.5, 0.1], np.float32),
        "intensity": np.array([0.0, 128.0, 3.25], np.float32),
        "reflectivity": np.array([0, 65535, 7], np.uint16),
    }
    path = write_pcd(tmp_path / "a.pcd", pts)
    text = path.read_text()
    assert text.startswith(HEADER.format(n=3))
    body = text[len(HEADER.format(n=3)) :]
    # float32 values printed with 8 significant digits (C++ stream precision 8), ints as ints.
    assert body == "0 0 0 0 0\n1.5 9.9999997e-06 -1.5 128 65535\n-12.345678 100 0.1 3.25 7\n"


def test_ascii_round_trip_float64_and_ints(tmp_path, rng):
    pts = make_points(rng)
    write_pcd(tmp_path / "a.pcd", pts)
    got = read_pcd(tmp_path / "a.pcd")
    assert got.dtype.names == ("x", "y", "z", "intensity", "reflectivity")
    assert got["x"].dtype == np.float64 and got["reflectivity"].dtype == np.uint16
    for name in ("x", "y", "z", "intensity"):
        expected = np.array([float(f"{v:.8g}") for v in pts[name].tolist()])
        np.testing.assert_array_equal(got[name], expected)
    np.testing.assert_array_equal(got["reflectivity"], pts["reflectivity"])


@pytest.mark.parametrize("data", ["binary", "binary_compressed"])
def test_binary_round_trip_exact(tmp_path, rng, data):
    pts = make_points(rng)
    write_pcd(tmp_path / "b.pcd", pts, data=data)
    got = read_pcd(tmp_path / "b.pcd")
    assert read_pcd_header(tmp_path / "b.pcd").data == data
    for name, values in pts.items():
        assert got[name].dtype == values.dtype
        np.testing.assert_array_equal(got[name], values)


def test_structured_input_extra_fields_and_selection(tmp_path, rng):
    n = 20
    arr = np.zeros(n, dtype=[("x", "f4"), ("ring", "u1"), ("t", "u4"), ("rgb", "f4", (3,)), ("lbl", "i2")])
    arr["x"] = rng.random(n)
    arr["ring"] = np.arange(n)
    arr["t"] = 4_000_000_000
    arr["rgb"] = rng.random((n, 3))
    arr["lbl"] = -np.arange(n)
    for data in ("ascii", "binary", "binary_compressed"):
        path = write_pcd(tmp_path / f"{data}.pcd", arr, data=data)
        got = read_pcd(path)
        assert got.dtype.names == arr.dtype.names
        np.testing.assert_array_equal(got["t"], arr["t"])
        np.testing.assert_array_equal(got["lbl"], arr["lbl"])
        np.testing.assert_allclose(got["rgb"], arr["rgb"], rtol=1e-7)
        sel = read_pcd(path, fields=["lbl", "x"])
        assert sel.dtype.names == ("lbl", "x")
    header = read_pcd_header(tmp_path / "ascii.pcd")
    assert header.counts == (1, 1, 1, 3, 1) and header.types == ("F", "U", "U", "F", "I")
    with pytest.raises(ValueError, match="no field.*intensity"):
        read_pcd(tmp_path / "ascii.pcd", fields=["intensity"])


def test_width_height_and_nan(tmp_path):
    pts = {"x": np.array([np.nan, 1, 2, 3], np.float32), "reflectivity": np.arange(4, dtype=np.uint16)}
    path = write_pcd(tmp_path / "o.pcd", pts, width=2, height=2)
    header = read_pcd_header(path)
    assert (header.width, header.height, header.points) == (2, 2, 4)
    assert path.read_text().splitlines()[11] == "nan 0"
    assert np.isnan(read_pcd(path)["x"][0])
    with pytest.raises(ValueError, match="does not match 4 points"):
        write_pcd(tmp_path / "bad.pcd", pts, width=3, height=2)


def test_overwrite_flag(tmp_path, rng):
    write_pcd(tmp_path / "a.pcd", make_points(rng, 5))
    with pytest.raises(FileExistsError):
        write_pcd(tmp_path / "a.pcd", make_points(rng, 5), overwrite=False)


def _ascii_file(tmp_path, n_header, body, name="f.pcd"):
    path = tmp_path / name
    path.write_text(HEADER.format(n=n_header) + body)
    return path


def test_truncated_ascii_names_counts(tmp_path):
    body = "1 2 3 4 5\n" * 4
    path = _ascii_file(tmp_path, 8, body)
    with pytest.raises(ValueError, match=r"f\.pcd: expected 8 points, found 4"):
        read_pcd(path)
    with pytest.raises(ValueError, match="expected 8 points, found 4"):
        check_pcd_quick(path)
    cut = _ascii_file(tmp_path, 4, body[:-4], "cut.pcd")  # last line cut mid-way
    with pytest.raises(ValueError, match="cut.pcd: line 15 .*expected 5 values, found 3"):
        read_pcd(cut)
    with pytest.raises(ValueError, match="last data line has 3 values, expected 5"):
        check_pcd_quick(cut)
    with pytest.raises(ValueError, match="last data line has 3 values"):
        check_pcd_quick(cut, count_lines=False)


@pytest.mark.parametrize(
    "body, message",
    [
        ("1 2 3 4 5\n1 2 x 4 5\n", r"line 13 \(point 2\): 'x' is not a valid F value for field 'z'"),
        ("1 2 3 4 5\n1 2 3 4 70000\n", "70000 does not fit field 'reflectivity'"),
        ("1 2 3 4 5\n1 2 3 4 5.5\n", "'5.5' is not a valid U value"),
        ("1 2 3 4 5\n1 2 3 4 5 6\n", "expected 5 values, found 6"),
    ],
)
def test_malformed_ascii_values(tmp_path, body, message):
    with pytest.raises(ValueError, match=message):
        read_pcd(_ascii_file(tmp_path, 2, body))


@pytest.mark.parametrize(
    "old, new, message",
    [
        ("DATA ascii", "DATA zip", "DATA 'zip'"),
        ("POINTS 2", "POINTS 3", "POINTS 3 but WIDTH x HEIGHT = 2 x 1"),
        ("SIZE 4 4 4 4 2", "SIZE 4 4 4 2", "5 FIELDS but 4 SIZE values"),
        ("TYPE F F F F U", "TYPE F F F F Q", "TYPE Q"),
        ("SIZE 4 4 4 4 2", "SIZE 4 4 4 4 3", "TYPE U SIZE 3"),
        ("WIDTH 2", "WIDTH two", "WIDTH 'two' is not a list of integers"),
        ("DATA ascii\n", "", "no DATA line"),
        ("VERSION 0.7", "COLOR red", "unknown key 'COLOR'"),
        ("FIELDS x y z intensity reflectivity", "FIELDS x y z x reflectivity", "duplicate field names"),
    ],
)
def test_malformed_header(tmp_path, old, new, message):
    text = HEADER.format(n=2).replace(old, new) + "1 2 3 4 5\n1 2 3 4 5\n"
    path = tmp_path / "h.pcd"
    path.write_text(text)
    with pytest.raises(ValueError, match=message):
        read_pcd(path)


def test_truncated_binary(tmp_path, rng):
    path = write_pcd(tmp_path / "b.pcd", make_points(rng, 100), data="binary")
    raw = path.read_bytes()
    path.write_bytes(raw[: len(raw) - 18 * 50])
    with pytest.raises(ValueError, match="expected 100 points .*found 50"):
        read_pcd(path)
    with pytest.raises(ValueError, match="expected 100 points, found 50"):
        check_pcd_quick(path)


def test_corrupt_compressed(tmp_path, rng):
    path = write_pcd(tmp_path / "c.pcd", make_points(rng, 100), data="binary_compressed")
    raw = path.read_bytes()
    offset = read_pcd_header(path).data_offset
    path.write_bytes(raw[:-10])
    with pytest.raises(ValueError, match="truncated binary_compressed"):
        read_pcd(path)
    with pytest.raises(ValueError, match="binary_compressed sizes inconsistent"):
        check_pcd_quick(path)
    comp, size = struct.unpack("<II", raw[offset : offset + 8])
    path.write_bytes(raw[:offset] + struct.pack("<II", comp, size + 4) + raw[offset + 8 :])
    with pytest.raises(ValueError, match="expected 1800"):
        read_pcd(path)


def test_lzf_known_stream_and_round_trip(rng):
    # Hand-made stream: literal "abc", then a back reference of length 5 at distance 3 ("abcab").
    stream = bytes([2]) + b"abc" + bytes([(3 << 5) | 0, 2])
    assert lzf_decompress(stream, 8) == b"abcabcab"
    with pytest.raises(ValueError, match="decodes to 8 bytes, expected 9"):
        lzf_decompress(stream, 9)
    with pytest.raises(ValueError, match="before the start"):
        lzf_decompress(bytes([(1 << 5), 0]), 3)
    for data in (b"", b"a", b"\0" * 1000, bytes(rng.integers(0, 3, 5000, dtype=np.uint8)), b"xy" * 300 + b"\0" * 266):
        packed = lzf_compress(data)
        assert lzf_decompress(packed, len(data)) == data
    assert len(lzf_compress(b"\0" * 10000)) < 200


def test_no_torch_import():
    code = "import sys, klane.io, klane.io.pcd; assert 'torch' not in sys.modules, 'torch imported'"
    subprocess.run([sys.executable, "-c", code], check=True)


def test_padding_fields_and_crlf(tmp_path):
    # PCL names padding "_"; the reader drops it. CRLF line endings are accepted.
    header = (
        "# .PCD v0.7\r\nVERSION 0.7\r\nFIELDS x _ reflectivity\r\nSIZE 4 1 2\r\nTYPE F U U\r\nCOUNT 1 3 1\r\n"
        "WIDTH 2\r\nHEIGHT 1\r\nVIEWPOINT 0 0 0 1 0 0 0\r\nPOINTS 2\r\nDATA binary\r\n"
    )
    record = np.dtype([("x", "<f4"), ("pad", "u1", (3,)), ("reflectivity", "<u2")])
    data = np.array([(1.5, (9, 9, 9), 7), (-2.0, (9, 9, 9), 65535)], dtype=record)
    path = tmp_path / "p.pcd"
    path.write_bytes(header.encode() + data.tobytes())
    got = read_pcd(path)
    assert got.dtype.names == ("x", "reflectivity")
    assert got["x"].tolist() == [1.5, -2.0] and got["reflectivity"].tolist() == [7, 65535]
    text = header.replace("DATA binary", "DATA ascii").replace("SIZE 4 1 2", "SIZE 4 1 2")
    path.write_bytes(text.encode() + b"1.5 9 9 9 7\r\n-2 9 9 9 65535\r\n")
    assert read_pcd(path)["reflectivity"].tolist() == [7, 65535]


def test_quick_check_expected_points(tmp_path, rng):
    path = write_pcd(tmp_path / "q.pcd", make_points(rng, 10))
    assert check_pcd_quick(path, expected_points=10).points == 10
    with pytest.raises(ValueError, match="q.pcd: header says 10 points, expected 131072"):
        check_pcd_quick(path, expected_points=131072)
