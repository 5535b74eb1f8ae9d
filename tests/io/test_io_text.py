"""description.txt, calib_seq.txt and description_frames_test.txt: parse, write, errors."""

from __future__ import annotations

import pytest

from klane.io import (
    Calibration,
    TestDescription,
    read_calib,
    read_description,
    read_test_descriptions,
    update_test_description,
    write_calib,
    write_description,
    write_test_descriptions,
)

TS1, TS2, TS3 = "000001234567890", "000001234599999", "000002000000001"


def test_description_round_trip(tmp_path):
    path = tmp_path / "description.txt"
    path.write_text("urban,daylight\n")
    assert read_description(path) == ["urban", "daylight"]
    path.write_text("highway, night,\n")
    assert read_description(path) == ["highway", "night"]
    path.write_text("urban,sunny\n")
    with pytest.raises(ValueError, match="description.txt: unknown condition word.*'sunny'"):
        read_description(path)
    assert read_description(path, strict=False) == ["urban", "sunny"]
    out = write_description(tmp_path / "d2.txt", ["highway", "daylight"])
    assert out.read_text() == "highway,daylight\n"
    with pytest.raises(FileExistsError):
        write_description(out, ["urban"])


def test_calib_round_trip_and_trailing_comma(tmp_path):
    path = tmp_path / "calib_seq.txt"
    path.write_text("1033.5,1032.25,960,600,-0.5,1.25,0.75,0.1,-0.02,-0.3,\n")
    calib = read_calib(path)
    assert calib == Calibration(1033.5, 1032.25, 960, 600, -0.5, 1.25, 0.75, 0.1, -0.02, -0.3)
    assert calib.as_list()[0] == 1033.5
    write_calib(path, Calibration(*([1.0] * 10)))
    assert path.read_text() == "1.0," * 10 + "\n"
    assert read_calib(path.with_name("calib_seq.txt.1.bak")) == calib  # previous file kept
    assert read_calib(path) == Calibration(*([1.0] * 10))
    write_calib(path, Calibration(*([2.0] * 10)))  # a second save keeps both generations
    assert read_calib(path.with_name("calib_seq.txt.1.bak")) == calib
    assert read_calib(path.with_name("calib_seq.txt.2.bak")) == Calibration(*([1.0] * 10))
    with pytest.raises(FileExistsError):
        write_calib(path, calib, overwrite=False)


def test_one_calibration_type(tmp_path):
    """calib_seq.txt, the projection and the app's edit check share klane.geometry.camera.Calibration: a file reads
    into it, its dict goes back through from_values unchanged, and the edit rule's ranges apply only to edits."""
    from klane.geometry import camera

    assert Calibration is camera.Calibration
    path = tmp_path / "calib_seq.txt"
    path.write_text("1033.5,1032.25,960,600,-0.5,1.25,0.75,0.1,-0.02,-0.3,\n")
    calib = read_calib(path)
    fields = ["fx", "fy", "px", "py", "roll", "pitch", "yaw", "x", "y", "z"]
    assert list(calib.as_dict()) == list(camera.CALIB_FIELDS) == fields
    assert camera.Calibration.from_values(calib.as_dict()) == calib
    path.write_text("1e300,1000,960,600,0,0,0,0,0,0,\n")  # finite, so a file may hold it; an edit may not
    with pytest.raises(ValueError, match="calibration fx = 1e\\+300 px out of range; expected 0 .. 100000 px"):
        camera.Calibration.from_values(read_calib(path).as_dict())
    values = calib.as_dict()
    del values["z"]
    values["w"] = 0.0
    with pytest.raises(ValueError, match="missing \\['z'\\], unknown \\['w'\\]"):
        camera.Calibration.from_values(values)


@pytest.mark.parametrize(
    "text, message",
    [
        ("1,2,3,4,5,6,7,8,9,\n", "expected 10 calibration values .*found 9"),
        ("1,2,3,4,5,6,7,8,9,10,11,\n", "expected 10 .*found 11"),
        ("1,2,3,nan,5,6,7,8,9,10,\n", "value 4 is 'nan', expected a finite number"),
        ("1,2,3,4,5,6,inf,8,9,10,\n", "value 7 is 'inf'"),
        ("1,2,3,4,5,6,x,8,9,10,\n", "value 7 is 'x', expected a number"),
    ],
)
def test_calib_errors(tmp_path, text, message):
    path = tmp_path / "calib_seq.txt"
    path.write_text(text)
    with pytest.raises(ValueError, match="calib_seq.txt: .*" + message):
        read_calib(path)


def test_test_descriptions_parse_and_write(tmp_path):
    # Reading accepts the published form (", " everywhere) and klane 0.1's older "<ts>,<n>, cond" form.
    path = tmp_path / "description_frames_test.txt"
    path.write_text(f"{TS1},4, urban, daylight, occ0\n{TS2}, 3, highway, night, curve, occ2\n")
    descs = read_test_descriptions(path)
    assert list(descs) == [TS1, TS2]
    assert descs[TS1] == TestDescription(TS1, 4, ("urban", "daylight", "occ0"))
    assert descs[TS2] == TestDescription(TS2, 3, ("highway", "night", "curve", "occ2"))
    assert descs[TS2].occlusion == "occ2"
    # Writing gives the published labelling tool's layout: ", " between fields, no newline after the last line.
    out = write_test_descriptions(tmp_path / "out.txt", descs)
    assert out.read_bytes() == f"{TS1}, 4, urban, daylight, occ0\n{TS2}, 3, highway, night, curve, occ2".encode()
    assert read_test_descriptions(out) == descs
    with pytest.raises(FileExistsError):
        write_test_descriptions(out, descs)


@pytest.mark.parametrize(
    "line, message",
    [
        (f"{TS3},4, urban, sunny, occ0", "line 2: unknown condition word.*'sunny'"),
        (f"{TS3},4, urban, occ0, occ1", "line 2: expected exactly one of occ0..occ6, found 2"),
        (f"{TS3},4, urban, daylight", "line 2: expected exactly one of occ0..occ6, found 0"),
        ("12345,4, urban, occ0", "line 2: time string '12345' is not 15 digits"),
        (f"{TS3},four, urban, occ0", "line 2: number of lanes 'four'"),
        (f"{TS3}", "line 2: expected '<ts>, <number of lanes>"),
        (f"{TS1},4, urban, occ0", f"line 2: time string {TS1} already described on line 1"),
    ],
)
def test_test_description_errors(tmp_path, line, message):
    path = tmp_path / "description_frames_test.txt"
    path.write_text(f"{TS1},4, urban, daylight, occ0\n{line}\n")
    with pytest.raises(ValueError, match="description_frames_test.txt: " + message):
        read_test_descriptions(path)


def test_test_description_validates_on_construction():
    with pytest.raises(ValueError, match="exactly one of occ0..occ6"):
        TestDescription(TS1, 2, ("urban",))


def test_update_keeps_other_lines_byte_for_byte(tmp_path):
    path = tmp_path / "description_frames_test.txt"
    original = f"{TS1},4, urban, daylight, occ0\r\n{TS2},3,highway,night,occ2\n\n{TS3},2, urban, night, occ1"
    path.write_bytes(original.encode())
    update_test_description(path, TestDescription(TS2, 5, ("urban", "daylight", "merging", "occ3")))
    lines = path.read_bytes().split(b"\n")
    assert lines[0] == f"{TS1},4, urban, daylight, occ0\r".encode()
    assert lines[1] == f"{TS2}, 5, urban, daylight, merging, occ3".encode()
    assert lines[2:] == [b"", f"{TS3},2, urban, night, occ1".encode()]
    # An appended line goes last without a newline; the line before it gets the newline it lacked.
    new_ts = "000009000000000"
    update_test_description(path, TestDescription(new_ts, 1, ("highway", "occ0")))
    assert path.read_bytes().endswith(f"occ1\n{new_ts}, 1, highway, occ0".encode())
    assert read_test_descriptions(path)[new_ts].num_lanes == 1
    # A klane 0.1 file ends with a newline: a replaced last line loses it, the other lines keep theirs.
    old = tmp_path / "old.txt"
    old.write_bytes(f"{TS1},4, urban, occ0\n{TS2},3, urban, occ1\n".encode())
    update_test_description(old, TestDescription(TS2, 2, ("urban", "occ2")))
    assert old.read_bytes() == f"{TS1},4, urban, occ0\n{TS2}, 2, urban, occ2".encode()
    update_test_description(old, TestDescription(TS1, 1, ("night", "occ0")))
    assert old.read_bytes() == f"{TS1}, 1, night, occ0\n{TS2}, 2, urban, occ2".encode()
    fresh = tmp_path / "new.txt"
    update_test_description(fresh, TestDescription(TS1, 1, ("urban", "occ0")))
    assert fresh.read_text() == f"{TS1}, 1, urban, occ0"


def test_text_files_too_large_are_refused_unread(tmp_path):
    path = tmp_path / "calib_seq.txt"
    path.write_bytes(b"1," * 40000)
    with pytest.raises(ValueError, match="calib_seq.txt: 80000 bytes, more than the 65536"):
        read_calib(path)


def test_calibration_refuses_booleans():
    # JSON true is a Python bool, an int subclass: a calibration value must be a real number.
    with pytest.raises(ValueError, match="Calibration.fx = True; expected a finite number"):
        Calibration(True, 1000.0, 960.0, 600.0, 0.0, 2.0, -1.0, 0.1, 0.0, -0.2)
