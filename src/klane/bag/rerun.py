"""A sequence as a rerun recording (``klane export-bag ROOT OUT.rrd --format rerun``): the optional extra
``pip install 'klane[rerun]'`` (rerun-sdk).

Entities (one "frame" timeline, a frame's index in time order):
- ``world/lidar/points``: Points3D of the cloud (no-return zeros left out);
- ``world/lidar/lanes``: with ``--lanes``, LineStrips3D of the frame's lanes (the polylines at the road's height),
  class ids = lane ids, coloured through the AnnotationContext on ``world`` (0 red ... 5 purple);
- ``world/lidar/camera``: the camera's optical frame (a static Transform3D from calib_seq.txt) with a Pinhole and
  the JPEG as an EncodedImage, so the viewer draws the lanes over the picture.
No torch.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from klane import constants as C

RERUN = "rerun"
INSTALL_HINT = "--format rerun needs the rerun extra: pip install 'klane[rerun]'"
TIMELINE = "frame"
LANE_NAMES = ("lane 0 (third left)", "lane 1", "lane 2 (ego left)", "lane 3 (ego right)", "lane 4", "lane 5")


def require_rerun():
    """The rerun module, or ImportError with the install line."""
    try:
        import rerun
    except ImportError:
        raise ImportError(INSTALL_HINT) from None
    return rerun


def write_rerun(
    path: Path, frames, stamp, cloud_points, strips_of, camera: bool, calib, pose, progress: bool
) -> tuple[int, int]:
    """Write the .rrd at ``path``; returns (images, lanes) written (arguments as klane.bag.foxglove's)."""
    from tqdm import tqdm

    from klane.bag.image import jpeg_size

    rr = require_rerun()
    rec = rr.RecordingStream("klane")
    rec.save(str(path))
    images = lanes = 0
    try:
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        rec.log(
            "world",
            rr.AnnotationContext(
                [rr.AnnotationInfo(id=k, label=LANE_NAMES[k], color=C.LANE_COLOURS[k]) for k in range(C.NUM_LANES)]
            ),
            static=True,
        )
        if camera and calib is not None:
            rotation, translation = pose
            rec.log("world/lidar/camera", rr.Transform3D(translation=translation, mat3x3=rotation), static=True)
        ordered = sorted(frames, key=stamp)
        for i, frame in enumerate(
            tqdm(ordered, desc="klane export-bag", unit="frame", disable=None if progress else True)
        ):
            rec.set_time(TIMELINE, sequence=i)
            points = cloud_points(frame)
            xyz = np.stack([points["x"], points["y"], points["z"]], axis=1).astype(np.float32)
            xyz = xyz[np.any(xyz != 0, axis=1)]
            rec.log("world/lidar/points", rr.Points3D(xyz, radii=0.03))
            strips = strips_of(frame, points)
            if strips is not None:
                rec.log(
                    "world/lidar/lanes",
                    rr.LineStrips3D([s[1] for s in strips], class_ids=[s[0] for s in strips], radii=0.075),
                )
                lanes += len(strips)
            if camera and calib is not None and frame.has("frontal_img"):
                data = frame.paths["frontal_img"].read_bytes()
                width, height = jpeg_size(data, str(frame.paths["frontal_img"]))
                k = [[calib.fx, 0.0, calib.px], [0.0, calib.fy, calib.py], [0.0, 0.0, 1.0]]
                rec.log(
                    "world/lidar/camera",
                    rr.Pinhole(image_from_camera=k, resolution=[width, height], camera_xyz=rr.ViewCoordinates.RDF),
                )
                rec.log("world/lidar/camera", rr.EncodedImage(contents=data, media_type="image/jpeg"))
                images += 1
    finally:
        rec.flush()  # blocks until the file sink has every message: the staged file is complete when moved
        rr.disconnect(recording=rec)
    return images, lanes
