"""A sequence as a native Foxglove MCAP (``klane export-bag ROOT OUT.mcap --format foxglove``): the optional extra
``pip install 'klane[foxglove]'`` (foxglove-sdk).

Per frame, at its stamp: a ``PointCloud`` (x y z intensity float32) in ``os_sensor``; with ``--lanes`` a
``SceneUpdate`` that deletes every entity, then one entity per lane holding one LinePrimitive (LINE_STRIP, the
lane's polyline at the road's height, coloured by lane id, as in the ROS export); the camera JPEG as a
``CompressedImage`` with its ``CameraCalibration`` and, with ``--lanes``, an ``ImageAnnotations`` on
``<lanes topic>/image`` (one LINE_STRIP PointsAnnotation per run of a lane's points in front of the camera, in
pixels through ``calib_seq.txt``, coloured by lane id: the lanes drawn on the image); and once a ``FrameTransform``
os_sensor -> camera (the optical frame). No torch.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

FOXGLOVE = "foxglove"
TF_TOPIC = "/tf"
INSTALL_HINT = "--format foxglove needs the foxglove extra: pip install 'klane[foxglove]'"


def require_foxglove():
    """The foxglove module, or ImportError with the install line."""
    try:
        import foxglove  # noqa: F401
        from foxglove import messages
    except ImportError:
        raise ImportError(INSTALL_HINT) from None
    return messages


def _ts(m, ns: int):
    return m.Timestamp(ns // 1_000_000_000, ns % 1_000_000_000)


def image_lanes_topic(lanes_topic: str) -> str:
    """The topic of the lanes drawn on the camera image (ImageAnnotations), beside the 3D lanes' topic."""
    return lanes_topic.rstrip("/") + "/image"


def image_runs(calib, xyz: np.ndarray) -> list[np.ndarray]:
    """The pixel polylines of one lane: its points in front of the camera projected through ``calib``
    (klane.geometry.camera.project_to_image), one (n, 2) array per run of consecutive visible points (n >= 2)."""
    from klane.geometry.camera import project_to_image

    uv, valid = project_to_image(calib, np.asarray(xyz, dtype=np.float64))
    runs, start = [], None
    for i, ok in enumerate([*valid.tolist(), False]):
        if ok and start is None:
            start = i
        elif not ok and start is not None:
            if i - start >= 2:
                runs.append(uv[start:i])
            start = None
    return runs


def _image_lanes(m, ns: int, calib, strips) -> list:
    out = []
    for _, xyz, rgb in strips:
        colour = m.Color(r=rgb[0], g=rgb[1], b=rgb[2], a=1.0)
        for run in image_runs(calib, xyz):
            out.append(
                m.PointsAnnotation(
                    timestamp=_ts(m, ns),
                    type=m.PointsAnnotationType.LineStrip,
                    points=[m.Point2(x=float(u), y=float(v)) for u, v in run],
                    outline_color=colour,
                    thickness=3.0,
                )
            )
    return out


def write_foxglove(
    path: Path,
    frames,
    stamp,
    cloud_points,
    strips_of,
    lidar_topic: str,
    camera_topic: str | None,
    info_topic: str | None,
    lanes_topic: str,
    calib,
    pose,
    lidar_frame: str,
    camera_frame: str,
    progress: bool,
    compress: bool = True,
) -> tuple[int, int]:
    """Write the MCAP at ``path`` (must not exist); returns (images, lanes) written.

    ``stamp(frame)`` -> ns; ``cloud_points(frame)`` -> the .pcd's structured points; ``strips_of(frame, points)``
    -> [(lane id, (N, 3), rgb)] or None without --lanes; ``pose`` -> (R, t) of the camera's optical frame.
    """
    import foxglove
    from foxglove import channels as ch
    from foxglove.mcap import MCAPCompression, MCAPWriteOptions
    from tqdm import tqdm

    from klane.bag.image import jpeg_size
    from klane.bag.lanes import quaternion

    m = require_foxglove()
    ctx = foxglove.Context()
    options = MCAPWriteOptions(compression=MCAPCompression.Zstd if compress else None)
    writer = foxglove.open_mcap(str(path), context=ctx, writer_options=options)
    images = lanes = 0
    try:
        cloud_ch = ch.PointCloudChannel(lidar_topic, context=ctx)
        lanes_ch = ch.SceneUpdateChannel(lanes_topic, context=ctx)
        image_ch = ch.CompressedImageChannel(camera_topic, context=ctx) if camera_topic else None
        info_ch = ch.CameraCalibrationChannel(info_topic, context=ctx) if info_topic else None
        marks_ch = (
            ch.ImageAnnotationsChannel(image_lanes_topic(lanes_topic), context=ctx) if image_ch and calib else None
        )
        if calib is not None:
            rotation, translation = pose
            q = quaternion(rotation)
            first = min(stamp(f) for f in frames)
            ch.FrameTransformChannel(TF_TOPIC, context=ctx).log(
                m.FrameTransform(
                    timestamp=_ts(m, first),
                    parent_frame_id=lidar_frame,
                    child_frame_id=camera_frame,
                    translation=m.Vector3(x=float(translation[0]), y=float(translation[1]), z=float(translation[2])),
                    rotation=m.Quaternion(x=q[0], y=q[1], z=q[2], w=q[3]),
                ),
                log_time=first,
            )
        fields = [
            m.PackedElementField(name=n, offset=4 * i, type=m.PackedElementFieldNumericType.Float32)
            for i, n in enumerate(("x", "y", "z", "intensity"))
        ]
        identity = m.Pose(position=m.Vector3(x=0.0, y=0.0, z=0.0), orientation=m.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0))
        for frame in tqdm(frames, desc="klane export-bag", unit="frame", disable=None if progress else True):
            ns = stamp(frame)
            if image_ch is not None and frame.has("frontal_img"):
                data = frame.paths["frontal_img"].read_bytes()
                width, height = jpeg_size(data, str(frame.paths["frontal_img"]))
                image_ch.log(
                    m.CompressedImage(timestamp=_ts(m, ns), frame_id=camera_frame, data=data, format="jpeg"),
                    log_time=ns,
                )
                if info_ch is not None:
                    info_ch.log(
                        m.CameraCalibration(
                            timestamp=_ts(m, ns),
                            frame_id=camera_frame,
                            width=width,
                            height=height,
                            distortion_model="plumb_bob",
                            D=[0.0] * 5,
                            K=[calib.fx, 0.0, calib.px, 0.0, calib.fy, calib.py, 0.0, 0.0, 1.0],
                            R=[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
                            P=[calib.fx, 0.0, calib.px, 0.0, 0.0, calib.fy, calib.py, 0.0, 0.0, 0.0, 1.0, 0.0],
                        ),
                        log_time=ns,
                    )
                images += 1
            points = cloud_points(frame)
            packed = np.stack([points[n] for n in ("x", "y", "z", "intensity")], axis=1).astype("<f4")
            cloud_ch.log(
                m.PointCloud(
                    timestamp=_ts(m, ns),
                    frame_id=lidar_frame,
                    pose=identity,
                    point_stride=16,
                    fields=fields,
                    data=packed.tobytes(),
                ),
                log_time=ns,
            )
            strips = strips_of(frame, points)
            if strips is None:
                continue
            entities = []
            for i, (lane_id, xyz, rgb) in enumerate(strips):
                line = m.LinePrimitive(
                    type=m.LinePrimitiveLineType.LineStrip,
                    pose=identity,
                    thickness=0.15,
                    scale_invariant=False,
                    points=[m.Point3(x=float(x), y=float(y), z=float(z)) for x, y, z in xyz],
                    color=m.Color(r=rgb[0], g=rgb[1], b=rgb[2], a=1.0),
                )
                entities.append(
                    m.SceneEntity(
                        timestamp=_ts(m, ns),
                        frame_id=lidar_frame,
                        id=f"lane{i}",
                        metadata=[m.KeyValuePair(key="lane_id", value=str(lane_id))],
                        lines=[line],
                    )
                )
            deletion = m.SceneEntityDeletion(timestamp=_ts(m, ns), type=m.SceneEntityDeletionType.All)
            lanes_ch.log(m.SceneUpdate(deletions=[deletion], entities=entities), log_time=ns)
            if marks_ch is not None and frame.has("frontal_img"):
                marks_ch.log(m.ImageAnnotations(points=_image_lanes(m, ns, calib, strips)), log_time=ns)
            lanes += len(strips)
    finally:
        writer.close()
    return images, lanes
