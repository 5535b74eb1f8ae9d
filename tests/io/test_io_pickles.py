"""Pickled arrays: round trips, shape/dtype/value checks, overwrite refusal, restricted unpickling."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from klane.io import (
    read_bev_image,
    read_bev_image_label,
    read_label,
    read_pillars,
    validate_label_array,
    write_bev_image,
    write_bev_image_label,
    write_label,
    write_pillars,
)


def empty_label():
    label = np.full((144, 150), 255, np.uint8)
    label[:, 144:] = np.arange(6, dtype=np.uint8)
    return label


def valid_label():
    label = empty_label()
    for row in range(20, 100):
        label[row, 60] = 2
        label[row, 80] = 3
    label[20:100, 146] = 255
    label[20:100, 147] = 255
    return label


def test_label_round_trip_and_no_overwrite(tmp_path):
    label = valid_label()
    path = write_label(tmp_path / "l.pickle", label)
    np.testing.assert_array_equal(read_label(path, validate=True), label)
    with pytest.raises(FileExistsError, match="already exists"):
        write_label(path, empty_label())
    write_label(path, empty_label(), overwrite=True)
    np.testing.assert_array_equal(read_label(path), empty_label())


def test_validate_label_problems():
    assert validate_label_array(valid_label()) == []
    bad = valid_label()
    bad[5, 5] = 9
    assert "values [9]" in validate_label_array(bad)[0]
    two = valid_label()
    two[30, 10] = 2
    assert any("lane 2 has more than one cell in row(s) [30]" in p for p in validate_label_array(two))
    ex = valid_label()
    ex[50, 147] = 3  # lane 3 is present in row 50, but the column says absent
    assert any("existence column 147" in p and "row 50" in p for p in validate_label_array(ex))
    assert "shape" in validate_label_array(np.zeros((144, 144), np.uint8))[0]
    assert "dtype" in validate_label_array(np.zeros((144, 150), np.int64))[0]


@pytest.mark.parametrize(
    "obj, message",
    [
        (np.zeros((144, 144), np.uint8), r"shape \(144, 144\), expected \(144, 150\)"),
        (np.zeros((144, 150), np.int64), "dtype int64, expected uint8"),
        ([1, 2], "is a list"),
    ],
)
def test_read_label_errors(tmp_path, obj, message):
    path = tmp_path / "bad.pickle"
    path.write_bytes(pickle.dumps(obj))
    with pytest.raises(ValueError, match="bad.pickle: .*" + message):
        read_label(path)


def test_read_label_bad_values_and_truncated(tmp_path):
    label = valid_label()
    label[0, 0] = 77
    path = tmp_path / "v.pickle"
    path.write_bytes(pickle.dumps(label))
    with pytest.raises(ValueError, match="v.pickle: invalid label: .*77"):
        read_label(path)
    good = pickle.dumps(valid_label())
    path.write_bytes(good[: len(good) // 2])
    with pytest.raises(ValueError, match="truncated or corrupt"):
        read_label(path)
    with pytest.raises(ValueError, match="refusing to write an invalid label"):
        write_label(tmp_path / "w.pickle", label)


def test_unpickler_refuses_other_classes(tmp_path):
    import collections

    path = tmp_path / "evil.pickle"
    path.write_bytes(pickle.dumps(collections.OrderedDict(a=1)))
    with pytest.raises(ValueError, match="references collections.OrderedDict"):
        read_label(path)


def test_pillars_round_trip(tmp_path, rng):
    pillars = rng.random((20736, 32, 7), dtype=np.float32)
    indices = rng.integers(0, 144, (20736, 3)).astype(np.int64)
    path = write_pillars(tmp_path / "p.pickle", pillars, indices)
    stored = pickle.loads(path.read_bytes())
    assert isinstance(stored, tuple) and stored[0].shape == (1, 20736, 32, 7) and stored[1].shape == (1, 20736, 3)
    got_p, got_i = read_pillars(path)
    np.testing.assert_array_equal(got_p, pillars)
    np.testing.assert_array_equal(got_i, indices)
    assert got_i.dtype == np.int32
    path.write_bytes(pickle.dumps((pillars[:100], indices)))
    with pytest.raises(ValueError, match=r"pillars has shape \(100, 32, 7\)"):
        read_pillars(path)
    path.write_bytes(pickle.dumps((pillars.astype(np.float64), indices)))
    assert read_pillars(path)[0].dtype == np.float32
    path.write_bytes(pickle.dumps((pillars.astype(np.int16), indices)))
    with pytest.raises(ValueError, match="dtype int16, expected float32"):
        read_pillars(path)
    path.write_bytes(pickle.dumps((pillars, indices.astype(np.float32))))
    with pytest.raises(ValueError, match="indices have dtype float32, expected an integer type"):
        read_pillars(path)
    path.write_bytes(pickle.dumps(pillars))
    with pytest.raises(ValueError, match="expected a pickled pair"):
        read_pillars(path)


def test_bev_images(tmp_path, rng):
    raster = rng.uniform(0, 300, (1152, 576)).astype(np.float32)  # raw intensity, not capped
    image, form = read_bev_image(write_bev_image(tmp_path / "b.pickle", raster))
    assert form == "released" and image.dtype == np.float32
    np.testing.assert_array_equal(image, raster)
    img = rng.integers(0, 256, (1152, 576, 3)).astype(np.uint8)
    (tmp_path / "old.pickle").write_bytes(pickle.dumps(img))  # what klane wrote before the released form
    image, form = read_bev_image(tmp_path / "old.pickle")
    assert form == "klane-rgb"
    np.testing.assert_array_equal(image, img)
    path = write_bev_image_label(tmp_path / "bl.pickle", img)
    np.testing.assert_array_equal(read_bev_image_label(path), img)
    with pytest.raises(FileExistsError):
        write_bev_image_label(path, img)
    with pytest.raises(ValueError, match=r"shape \(576, 1152\), expected \(1152, 576\)"):
        write_bev_image(tmp_path / "x.pickle", raster.T)
    with pytest.raises(ValueError, match="dtype float64, expected float32"):
        write_bev_image(tmp_path / "x.pickle", raster.astype(np.float64))
    with pytest.raises(ValueError, match=r"shape \(1152, 576, 3\), expected \(1152, 576\)"):
        write_bev_image(tmp_path / "x.pickle", img)  # a writer never writes the older form
    (tmp_path / "f.pickle").write_bytes(pickle.dumps(img.astype(np.float32)))
    with pytest.raises(ValueError, match=r"f.pickle: bev_image has shape \(1152, 576, 3\), dtype float32; expected"):
        read_bev_image(tmp_path / "f.pickle")
    (tmp_path / "d.pickle").write_bytes(pickle.dumps(raster.astype(np.float64)))
    with pytest.raises(ValueError, match="d.pickle: bev_image has shape .*dtype float64; expected the released"):
        read_bev_image(tmp_path / "d.pickle")


def test_empty_and_oversized_pickles_refused_unread(tmp_path):
    path = tmp_path / "bev_tensor_label_x.pickle"
    path.write_bytes(b"")
    with pytest.raises(ValueError, match=r"bev_tensor_label_x\.pickle: empty file, expected a pickle"):
        read_label(path)
    path.write_bytes(pickle.dumps(np.zeros(300_000, np.float32)))  # 1.2 MB: no label is that large
    with pytest.raises(ValueError, match=r"\d+ bytes, more than the 1048576 a file of this kind"):
        read_label(path)


def test_pickle_asking_for_impossible_memory(tmp_path):
    # BINBYTES8 declaring 2**62 bytes: the unpickler tries to allocate them before reading.
    path = tmp_path / "bomb.pickle"
    path.write_bytes(b"\x80\x04\x8e" + (1 << 62).to_bytes(8, "little") + b"abc.")
    with pytest.raises(ValueError, match=r"bomb\.pickle: not a valid pickle of numpy arrays \(it asks for more memory"):
        read_label(path)


def test_pillars_strict_and_problems(tmp_path, rng):
    from klane.io.pickles import pillar_problems

    pillars = rng.random((20736, 32, 7), dtype=np.float32)
    indices = np.zeros((20736, 3), np.int32)
    indices[:, 1:] = rng.integers(0, 145, (20736, 2))
    assert pillar_problems(pillars, indices) == []
    path = tmp_path / "p.pickle"
    path.write_bytes(pickle.dumps((pillars, indices)))  # no leading batch dimension: the published loader fails
    assert read_pillars(path)[0].shape == (20736, 32, 7)
    with pytest.raises(ValueError, match=r"pillars has shape \(20736, 32, 7\), expected \(1, 20736, 32, 7\)"):
        read_pillars(path, strict=True)
    path.write_bytes(pickle.dumps((pillars[None].astype(np.float64), indices[None])))
    with pytest.raises(ValueError, match="pillars have dtype float64, expected float32"):
        read_pillars(path, strict=True)
    pillars[7, 3, 2] = np.nan
    pillars[9, 0, 0] = -np.inf
    indices[5] = (0, 145, 3)
    indices[6] = (1, 0, 0)
    indices[8] = (0, 3, -1)
    problems = pillar_problems(pillars, indices)
    assert problems == [
        "2 pillar(s) hold NaN or infinite features (first: pillar 7)",
        "3 pillar index row(s) outside (0, 0..144, 0..144) (first: row 5 = (0, 145, 3))",
    ]


def _short_str(text: str) -> bytes:
    data = text.encode()
    return b"\x8c" + bytes([len(data)]) + data  # SHORT_BINUNICODE


@pytest.mark.parametrize(
    "module, name", [("numpy.dtypes", "__builtins__.get"), ("numpy", "dtype.__init__.__globals__.get")]
)
def test_dotted_names_cannot_reach_eval(tmp_path, module, name):
    # Protocol 4 resolves "a.b.c" attribute by attribute: an allowed module must not lead to builtins.eval.
    marker = tmp_path / "marker"
    code = f"__import__('pathlib').Path({str(marker)!r}).touch()"
    evil = tmp_path / "evil.pickle"
    evil.write_bytes(
        b"\x80\x04"
        + _short_str(module)
        + _short_str(name)
        + b"\x93"
        + _short_str("eval")
        + b"\x85R"
        + _short_str(code)
        + b"\x85R."
    )
    with pytest.raises(ValueError, match=rf"evil\.pickle: pickle references {module}\.{name}; only numpy arrays"):
        read_label(evil)
    assert not marker.exists()
