"""export-bag --format rerun: the .rrd read back with rerun's own RrdReader, compared with the tree's lanes."""

from __future__ import annotations

import importlib.util
import os

import numpy as np
import pytest

import klane.io as kio
from klane.bag import export_bag
from klane.cli import main
from klane.io.lanes import label_runs

HAVE_RERUN = importlib.util.find_spec("rerun") is not None


def _rows(path) -> dict[str, list]:
    """{"entity:component": [(frame index or None, value), ...]} of every chunk in the file."""
    from rerun.chunk import RrdReader

    out: dict[str, list] = {}
    for chunk in RrdReader(path).stream():
        batch = chunk.to_record_batch()
        names = batch.schema.names
        frames = batch.column(names.index("frame")).to_pylist() if "frame" in names else [None] * batch.num_rows
        for name in names:
            if ":" in name:
                for frame, value in zip(frames, batch.column(name).to_pylist()):
                    out.setdefault(f"{chunk.entity_path}:{name}", []).append((frame, value))
    return out


@pytest.mark.skipif(
    not HAVE_RERUN,
    reason="the rerun extra is not installed (pip install 'klane[rerun]'; not in dev: a 187 MB wheel and pyarrow)",
)
@pytest.mark.slow  # ~2 s
def test_rerun_recording_holds_the_lanes_points_and_camera(sim_tree, tmp_path):
    out = tmp_path / "drive.rrd"
    result = export_bag(sim_tree, out, fmt="rerun", lanes="labels")
    rows = _rows(out)
    frames = sorted((f for f in kio.DatasetIndex(sim_tree).frames if f.has("pc")), key=lambda f: f.ts)
    strips = sorted(rows["/world/lidar/lanes:LineStrips3D:strips"], key=lambda r: r[0])
    ids = sorted(rows["/world/lidar/lanes:LineStrips3D:class_ids"], key=lambda r: r[0])
    assert [f for f, _ in strips] == list(range(len(frames)))
    total = 0
    for frame, (_, got), (_, got_ids) in zip(frames, strips, ids):
        lanes = label_runs(kio.read_label(frame.paths["label"]))
        assert got_ids == [lane.id for lane in lanes]  # class ids = lane ids (coloured by the AnnotationContext)
        for strip, lane in zip(got, lanes):
            np.testing.assert_allclose(np.asarray(strip)[:, :2], lane.points, atol=1e-5)  # float32 in rerun
        total += len(lanes)
    assert result.lanes == total
    calib = kio.read_calib(sim_tree / "train/seq_1/calib_seq.txt")
    (_, k), *_ = rows["/world/lidar/camera:Pinhole:image_from_camera"]
    # column-major 3 x 3
    np.testing.assert_allclose(
        np.asarray(k).reshape(3, 3).T, [[calib.fx, 0, calib.px], [0, calib.fy, calib.py], [0, 0, 1]], rtol=1e-6
    )
    assert len(rows["/world/lidar/camera:EncodedImage:blob"]) == 2
    assert len(rows["/world:AnnotationContext:context"]) == 1


@pytest.mark.skipif(HAVE_RERUN, reason="checks the message without the rerun extra")
def test_without_the_extra_one_line_names_the_install(sim_tree, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["export-bag", str(sim_tree), "drive.rrd", "--format", "rerun"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "pip install 'klane[rerun]'" in err
    assert os.listdir(tmp_path) == []
