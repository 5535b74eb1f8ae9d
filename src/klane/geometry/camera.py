"""Lidar -> front camera projection with the K-Lane calibration (docs/format.md).

A lidar point p maps to the camera as p_c = R p + t with R = Rz(yaw) Ry(pitch) Rx(roll) (degrees) and
t = (x, y, z) metres. The camera frame keeps the lidar's axes (x forward, y left, z up), so
u = px - fx * y_c / x_c and v = py - fy * z_c / x_c; points with x_c <= 0 are behind the camera.

:class:`Calibration` is klane's one calibration type: calib_seq.txt reads into it (klane.io.text), the app
checks an edit with :meth:`Calibration.from_values`, and the projection takes it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import astuple, dataclass, fields

import numpy as np

from klane import constants as C


@dataclass(frozen=True)
class Calibration:
    """Camera calibration of a sequence (calib_seq.txt); the fields in file order.

    Attributes:
        fx, fy, px, py: intrinsics in pixels.
        roll, pitch, yaw: extrinsic rotation in degrees (R = Rz(yaw) Ry(pitch) Rx(roll)).
        x, y, z: extrinsic translation in metres (p_cam = R p_lidar + t).
    """

    fx: float
    fy: float
    px: float
    py: float
    roll: float
    pitch: float
    yaw: float
    x: float
    y: float
    z: float

    def __post_init__(self):
        for name, value in zip(self.__dataclass_fields__, astuple(self)):
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"Calibration.{name} = {value!r}; expected a finite number")

    def as_list(self) -> list[float]:
        """The ten values in file order: fx, fy, px, py, roll, pitch, yaw, x, y, z."""
        return [float(v) for v in astuple(self)]

    def as_dict(self) -> dict[str, float]:
        """{field: value} in file order."""
        return dict(zip(CALIB_FIELDS, self.as_list()))

    @classmethod
    def from_values(cls, values: Mapping[str, float]) -> Calibration:
        """A calibration an editor may write: exactly the ten fields, finite numbers, positive focal lengths and
        each value within CALIB_RANGES (a 1e300 focal length is finite but nonsense). ValueError names the field."""
        missing = [k for k in CALIB_FIELDS if k not in values]
        extra = [k for k in values if k not in CALIB_FIELDS]
        if missing or extra:
            raise ValueError(f"calibration needs exactly {', '.join(CALIB_FIELDS)}; missing {missing}, unknown {extra}")
        for k in CALIB_FIELDS:
            value = values[k]
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"calibration {k} = {value!r} is not a finite number")
            lo, hi, unit = CALIB_RANGES[k]
            if k in ("fx", "fy") and value <= 0:
                raise ValueError(f"calibration {k} = {value} must be positive (pixels)")
            if not lo <= value <= hi:
                raise ValueError(f"calibration {k} = {value} {unit} out of range; expected {lo:g} .. {hi:g} {unit}")
        return cls(**{k: float(values[k]) for k in CALIB_FIELDS})


CALIB_FIELDS = tuple(f.name for f in fields(Calibration))
# Plausible values of an edited calibration: (low, high, unit) per field.
CALIB_RANGES = {k: (0.0, 1e5, "px") for k in ("fx", "fy")}
CALIB_RANGES.update({k: (-1e5, 1e5, "px") for k in ("px", "py")})
CALIB_RANGES.update({k: (-180.0, 180.0, "deg") for k in ("roll", "pitch", "yaw")})
CALIB_RANGES.update({k: (-100.0, 100.0, "m") for k in ("x", "y", "z")})


def placeholder_calibration(camera_size: tuple[int, int] | None = None) -> Calibration:
    """The one placeholder calibration, for a sequence without one (``klane import-bag`` without --calib, the app's
    calibration form before a value is typed): a 90 degree horizontal field of view, the principal point at the
    image centre, the camera at the lidar without rotation. ``camera_size``: (width, height) pixels, K-Lane's
    camera (klane.constants.CAMERA_SIZE) when None."""
    width, height = camera_size or C.CAMERA_SIZE
    f = width / 2.0
    return Calibration(f, f, width / 2.0, height / 2.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def rotation_from_rpy(roll_deg: float, pitch_deg: float, yaw_deg: float) -> np.ndarray:
    """(3, 3) float64 R = Rz(yaw) @ Ry(pitch) @ Rx(roll), angles in degrees."""
    r, p, y = np.deg2rad([roll_deg, pitch_deg, yaw_deg])
    rx = np.array([[1, 0, 0], [0, np.cos(r), -np.sin(r)], [0, np.sin(r), np.cos(r)]])
    ry = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
    rz = np.array([[np.cos(y), -np.sin(y), 0], [np.sin(y), np.cos(y), 0], [0, 0, 1]])
    return rz @ ry @ rx


def camera_from_lidar(calib: Calibration) -> np.ndarray:
    """(4, 4) float64 homogeneous transform taking lidar points to the camera frame."""
    out = np.eye(4)
    out[:3, :3] = rotation_from_rpy(calib.roll, calib.pitch, calib.yaw)
    out[:3, 3] = (calib.x, calib.y, calib.z)
    return out


def project_to_image(
    calib: Calibration, xyz: np.ndarray, image_size: tuple[int, int] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Project lidar points to pixels.

    Args:
        calib: the sequence's calibration.
        xyz: (N, 3) lidar-frame points in metres.
        image_size: optional (width, height); if given, points outside the image are also invalid.

    Returns:
        uv: (N, 2) float64 pixel coordinates (u right, v down); NaN where the point is behind the camera.
        valid: (N,) bool, True where x_c > 0 (and inside the image when ``image_size`` is given).
    """
    xyz = np.asarray(xyz, dtype=np.float64)
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise ValueError(f"xyz has shape {xyz.shape}, expected (N, 3)")
    cam_from_lidar = camera_from_lidar(calib)
    p_c = xyz @ cam_from_lidar[:3, :3].T + cam_from_lidar[:3, 3]  # (N, 3) camera frame
    valid = p_c[:, 0] > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        u = calib.px - calib.fx * p_c[:, 1] / p_c[:, 0]
        v = calib.py - calib.fy * p_c[:, 2] / p_c[:, 0]
    uv = np.stack([u, v], axis=1)  # (N, 2)
    uv[~valid] = np.nan
    valid &= np.isfinite(uv).all(axis=1)
    if image_size is not None:
        width, height = image_size
        valid &= (uv[:, 0] >= 0) & (uv[:, 0] < width) & (uv[:, 1] >= 0) & (uv[:, 1] < height)
    return uv, valid


def ground_points(calib: Calibration, uv: np.ndarray, z: float = C.ROAD_Z_M) -> tuple[np.ndarray, np.ndarray]:
    """The inverse of :func:`project_to_image` on the road: where the ray through each pixel meets the plane
    z = ``z`` of the lidar frame (klane.constants.ROAD_Z_M, the height the app and the published tools draw lanes
    at). The app's camera pane adds a clicked vertex through the same rule (static/camera.js ``groundPoint``).

    Args:
        calib: the sequence's calibration.
        uv: (N, 2) pixel coordinates (u right, v down).
        z: the road's height in the lidar frame, metres.

    Returns:
        xyz: (N, 3) float64 lidar-frame points (z column = ``z``); NaN where the ray does not reach the road.
        valid: (N,) bool, True where the ray meets the plane in front of the camera (not at or above the horizon).
    """
    uv = np.asarray(uv, dtype=np.float64)
    if uv.ndim != 2 or uv.shape[1] != 2:
        raise ValueError(f"uv has shape {uv.shape}, expected (N, 2)")
    rot = rotation_from_rpy(calib.roll, calib.pitch, calib.yaw)
    t = np.array([calib.x, calib.y, calib.z])
    centre = -rot.T @ t  # the camera's centre in the lidar frame
    # camera-frame ray (x forward, y left, z up): y/x = (px - u) / fx, z/x = (py - v) / fy
    ray_c = np.stack([np.ones(len(uv)), (calib.px - uv[:, 0]) / calib.fx, (calib.py - uv[:, 1]) / calib.fy], axis=1)
    ray = ray_c @ rot  # (N, 3): R^T applied to each row
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = (z - centre[2]) / ray[:, 2]
    valid = np.isfinite(lam) & (lam > 0)
    xyz = centre + lam[:, None] * ray
    xyz[:, 2] = z
    xyz[~valid] = np.nan
    return xyz, valid
