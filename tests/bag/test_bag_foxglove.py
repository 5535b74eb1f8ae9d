"""export-bag --format foxglove: the native Foxglove MCAP, read back record by record and decoded with the schemas
the file carries (protobuf), compared with the tree's lanes, clouds and calibration."""

from __future__ import annotations

import importlib.util
import os
import struct

import numpy as np
import pytest

import klane.io as kio
from klane import constants as C
from klane.bag import exporter
from klane.bag.lanes import camera_info_topic
from klane.cli import main
from klane.io.lanes import label_runs

HAVE_FOXGLOVE = importlib.util.find_spec("foxglove") is not None
needs_foxglove = pytest.mark.skipif(
    not HAVE_FOXGLOVE and not os.environ.get("CI"),
    reason="the foxglove extra is not installed (pip install 'klane[foxglove]'); CI installs it with dev",
)
MAGIC = b"\x89MCAP0\r\n"


def _string(buf: bytes, at: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", buf, at)
    return buf[at + 4 : at + 4 + n].decode(), at + 4 + n


def _records(buf: bytes):
    at = 0
    while at < len(buf):
        op, n = struct.unpack_from("<BQ", buf, at)
        yield op, buf[at + 9 : at + 9 + n]
        at += 9 + n


def read_mcap(path) -> dict[str, list]:
    """{topic: [(log_ns, decoded protobuf message)]} of an uncompressed MCAP file."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    data = path.read_bytes()
    assert data[:8] == MAGIC and data[-8:] == MAGIC
    schemas, channels, out = {}, {}, {}

    def walk(buf):
        for op, body in _records(buf):
            if op == 0x03:  # Schema
                (sid,) = struct.unpack_from("<H", body)
                name, at = _string(body, 2)
                encoding, at = _string(body, at)
                (n,) = struct.unpack_from("<I", body, at)
                assert encoding == "protobuf"
                pool = descriptor_pool.DescriptorPool()
                for fd in descriptor_pb2.FileDescriptorSet.FromString(body[at + 4 : at + 4 + n]).file:
                    pool.Add(fd)
                schemas[sid] = message_factory.GetMessageClass(pool.FindMessageTypeByName(name))
            elif op == 0x04:  # Channel
                cid, sid = struct.unpack_from("<HH", body)
                topic, _ = _string(body, 4)
                channels[cid] = (topic, sid)
            elif op == 0x05:  # Message
                cid, _, log_ns, _ = struct.unpack_from("<HIQQ", body)
                topic, sid = channels[cid]
                out.setdefault(topic, []).append((log_ns, schemas[sid].FromString(body[22:])))
            elif op == 0x06:  # Chunk
                _, _, _, _ = struct.unpack_from("<QQQI", body)
                compression, at = _string(body, 28)
                assert compression == "", "the tests write without compression"
                (n,) = struct.unpack_from("<Q", body, at)
                walk(body[at + 8 : at + 8 + n])

    walk(data[8:-8])
    return out


def _stamp(ts: str) -> int:
    return int(ts[:6]) * 1_000_000_000 + int(ts[6:])


@needs_foxglove
@pytest.mark.slow  # ~1.5 s
def test_foxglove_file_holds_clouds_lanes_and_camera(sim_tree, tmp_path, monkeypatch):
    monkeypatch.setattr(exporter, "FOXGLOVE_COMPRESS", False)
    out = tmp_path / "drive.mcap"
    result = exporter.export_bag(sim_tree, out, fmt="foxglove", lanes="labels")
    msgs = read_mcap(out)
    frames = sorted((f for f in kio.DatasetIndex(sim_tree).frames if f.has("pc")), key=lambda f: f.ts)
    assert [t for t, _ in msgs["/klane/lanes"]] == [_stamp(f.ts) for f in frames]
    total = 0
    for frame, (_, update), (_, cloud) in zip(frames, msgs["/klane/lanes"], msgs["/os_cloud_node/points"]):
        # every frame first deletes what the last one drew
        assert [d.type for d in update.deletions] == [1]  # SceneEntityDeletion.ALL
        lanes = label_runs(kio.read_label(frame.paths["label"]))
        assert len(update.entities) == len(lanes) > 0
        for entity, lane in zip(update.entities, lanes):
            (line,) = entity.lines
            assert entity.frame_id == "os_sensor" and line.type == 0  # LINE_STRIP
            np.testing.assert_array_equal([[p.x, p.y] for p in line.points], lane.points)
            rgb = np.array([line.color.r, line.color.g, line.color.b]) * 255
            np.testing.assert_allclose(rgb, C.LANE_COLOURS[lane.id], atol=1e-3)
            assert {kv.key: kv.value for kv in entity.metadata} == {"lane_id": str(lane.id)}
        total += len(lanes)
        points = kio.read_pcd(frame.paths["pc"])
        packed = np.frombuffer(cloud.data, dtype="<f4").reshape(-1, 4)
        assert cloud.point_stride == 16 and [f.name for f in cloud.fields] == ["x", "y", "z", "intensity"]
        np.testing.assert_array_equal(packed[:, 0], points["x"].astype(np.float32))
        np.testing.assert_array_equal(packed[:, 3], points["intensity"].astype(np.float32))
    assert result.lanes == total and result.images == 2
    calib = kio.read_calib(sim_tree / "train/seq_1/calib_seq.txt")
    (_, info), _ = msgs[camera_info_topic("/camera/image_color/compressed")]
    assert list(info.K) == [calib.fx, 0, calib.px, 0, calib.fy, calib.py, 0, 0, 1]
    (_, image), _ = msgs["/camera/image_color/compressed"]
    assert image.data == frames[0].paths["frontal_img"].read_bytes() and image.frame_id == "camera"
    ((_, tf),) = msgs["/tf"]
    assert (tf.parent_frame_id, tf.child_frame_id) == ("os_sensor", "camera")
    # the lanes on the image: each lane's visible points through the calibration, in its colour
    from klane.bag.foxglove import image_runs
    from klane.geometry.camera import project_to_image

    ((_, update), (_, marks)) = msgs["/klane/lanes"][0], msgs["/klane/lanes/image"][0]
    expected = []
    for entity in update.entities:
        (line,) = entity.lines
        xyz = np.array([[p.x, p.y, p.z] for p in line.points])
        _, valid = project_to_image(calib, xyz)
        assert valid.sum() >= 2  # the sim's lanes run ahead of the car: on the image
        expected += [(run, (line.color.r, line.color.g, line.color.b)) for run in image_runs(calib, xyz)]
    assert len(marks.points) == len(expected) > 0
    for got, (run, rgb) in zip(marks.points, expected):
        assert got.DESCRIPTOR.fields_by_name["type"].enum_type.values_by_number[got.type].name == "LINE_STRIP"
        np.testing.assert_allclose([[p.x, p.y] for p in got.points], run, rtol=1e-6)
        assert (got.outline_color.r, got.outline_color.g, got.outline_color.b) == pytest.approx(rgb)


@pytest.mark.skipif(HAVE_FOXGLOVE, reason="checks the message without the foxglove extra")
def test_without_the_extra_one_line_names_the_install(sim_tree, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["export-bag", str(sim_tree), "drive.mcap", "--format", "foxglove"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "pip install 'klane[foxglove]'" in err
    assert os.listdir(tmp_path) == []
