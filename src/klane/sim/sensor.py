"""Lidar sensor models as data: beam elevations, columns, mounting height, noise and drop rates."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class SensorModel:
    """A spinning multi-beam lidar.

    Attributes:
        name: short name used on the command line (``--sensor``).
        elevations_deg: beam elevations, top beam first (degrees, positive up). Row ``i`` of the organised
            cloud is beam ``i``.
        columns: azimuth columns per revolution. Column ``c`` looks at azimuth ``pi - 2 pi (c + 0.5) / columns``
            (column 0 just left of straight behind, sweeping clockwise seen from above, as Ouster firmware does).
        height_m: mounting height of the optical centre above the road surface.
        max_range_m / min_range_m: returns outside this range are dropped (written as zeros).
        range_noise_m: 1-sigma range noise at high signal; grows as the signal falls.
        drop_rate: base probability that a return is lost whatever the target.
        beam_azimuth_offsets_deg: per-beam azimuth offsets (degrees), repeating over the beams; empty = none.
    """

    name: str
    elevations_deg: tuple[float, ...]
    columns: int = 2048
    height_m: float = 1.55
    max_range_m: float = 240.0
    min_range_m: float = 0.5
    range_noise_m: float = 0.02
    drop_rate: float = 0.02
    beam_azimuth_offsets_deg: tuple[float, ...] = field(default_factory=tuple)

    @property
    def beams(self) -> int:
        return len(self.elevations_deg)

    @property
    def num_points(self) -> int:
        return self.beams * self.columns

    def ray_directions(self) -> np.ndarray:
        """Unit ray directions in the sensor frame, beam-major organised order.

        Returns:
            (beams * columns, 3) float64; x forward, y left, z up.
        """
        elev = np.deg2rad(np.asarray(self.elevations_deg, dtype=np.float64))[:, None]  # (B, 1)
        az = np.pi - 2.0 * np.pi * (np.arange(self.columns) + 0.5) / self.columns  # (W,)
        az = np.broadcast_to(az[None, :], (self.beams, self.columns)).copy()  # (B, W)
        if self.beam_azimuth_offsets_deg:
            offs = np.resize(np.deg2rad(np.asarray(self.beam_azimuth_offsets_deg)), self.beams)
            az = az + offs[:, None]
        cos_e = np.cos(elev)
        dirs = np.stack([cos_e * np.cos(az), cos_e * np.sin(az), np.broadcast_to(np.sin(elev), az.shape)], axis=-1)
        return dirs.reshape(-1, 3)


def _uniform(top_deg: float, bottom_deg: float, beams: int) -> tuple[float, ...]:
    return tuple(float(v) for v in np.linspace(top_deg, bottom_deg, beams))


def _vlp32() -> tuple[float, ...]:
    # Velodyne VLP-32C: non-uniform, dense near the horizon, +15 to -25 degrees.
    angles = [
        15.0,
        10.333,
        7.0,
        4.667,
        3.333,
        2.333,
        1.667,
        1.333,
        1.0,
        0.667,
        0.333,
        0.0,
        -0.333,
        -0.667,
        -1.0,
        -1.333,
        -1.667,
        -2.0,
        -2.333,
        -2.667,
        -3.0,
        -3.333,
        -3.667,
        -4.0,
        -4.667,
        -5.333,
        -6.148,
        -7.254,
        -8.843,
        -11.31,
        -15.639,
        -25.0,
    ]
    return tuple(sorted(angles, reverse=True))


SENSORS: dict[str, SensorModel] = {
    # K-Lane's sensor: Ouster OS2-64, uniform beams over 22.5 degrees, 2048 x 10 Hz mode.
    "os2-64": SensorModel("os2-64", _uniform(11.25, -11.25, 64), columns=2048, max_range_m=240.0),
    # Ouster OS1-128: 45 degrees vertical, shorter range, noisier.
    "os1-128": SensorModel(
        "os1-128", _uniform(22.5, -22.5, 128), columns=2048, max_range_m=120.0, range_noise_m=0.03, min_range_m=0.3
    ),
    # A 32-beam unit (Velodyne VLP-32C layout), 0.2 degree columns at 10 Hz.
    "vlp-32": SensorModel("vlp-32", _vlp32(), columns=1800, max_range_m=200.0, range_noise_m=0.03, min_range_m=1.0),
}


def get_sensor(name: str | SensorModel) -> SensorModel:
    """Look a sensor up by name (or pass a SensorModel through)."""
    if isinstance(name, SensorModel):
        return name
    if name not in SENSORS:
        raise ValueError(f"unknown sensor {name!r}; choose from {sorted(SENSORS)}")
    return SENSORS[name]
