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
            The cloud is NOT destaggered (the 2021 Ouster ROS driver wrote column c of every beam as fired), so
            a column's beams look at slightly different azimuths.
        beam_gain_sigma: log-normal spread of the per-beam intensity gain (uncalibrated receiver sensitivity);
            the range-compensated reflectivity divides it out again.
        sweep_s: duration of one revolution; column c fires at (c + 0.5) / columns * sweep_s after the sweep
            starts, so a moving sensor sees the scene from a slightly different place per column (motion skew).
        roof_clearance_m, roof_front_m, roof_rear_m, roof_half_width_m: the ego vehicle's roof below the sensor
            (height of the optical centre above the roof edge; distance from the sensor to the roof's front,
            rear and side edges). Rays steeper than the roof edge hit the ego car and are written as no return.
            roof_clearance_m = 0 disables it.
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
    beam_gain_sigma: float = 0.0
    sweep_s: float = 0.1
    roof_clearance_m: float = 0.0
    roof_front_m: float = 1.0
    roof_rear_m: float = 1.5
    roof_half_width_m: float = 0.8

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

    def column_times_s(self) -> np.ndarray:
        """(beams * columns,) float64: firing time of every ray relative to mid-sweep (straight ahead = 0)."""
        t = ((np.arange(self.columns) + 0.5) / self.columns - 0.5) * self.sweep_s
        return np.tile(t, self.beams)

    def beam_gains(self) -> np.ndarray:
        """(beams,) float64 per-beam intensity gain of this unit (fixed: one draw from a constant seed)."""
        if self.beam_gain_sigma <= 0:
            return np.ones(self.beams)
        return np.random.default_rng(2021).lognormal(0.0, self.beam_gain_sigma, self.beams)

    def roof_blocked(self, dirs_sensor: np.ndarray) -> np.ndarray:
        """(N,) bool: rays (sensor frame) that hit the ego vehicle's roof before leaving it."""
        if self.roof_clearance_m <= 0:
            return np.zeros(len(dirs_sensor), bool)
        dx, dy, dz = dirs_sensor[:, 0], dirs_sensor[:, 1], dirs_sensor[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            # Horizontal distance to the roof rectangle's edge along the ray's azimuth.
            tx = np.where(dx > 0, self.roof_front_m, self.roof_rear_m) / np.abs(dx)
            ty = self.roof_half_width_m / np.abs(dy)
            t_edge = np.minimum(tx, ty)  # along the (unit) ray's horizontal part, in metres of ray length
        return dz * t_edge < -self.roof_clearance_m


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
    # Per-beam azimuth offsets: the OS2-128 "U" unit's pattern +2.07, +0.66, -0.71, -2.08 deg repeating over the
    # beams [C: ouster_example tests/pcaps/OS-2-128-U1_v2.3.0_1024x10.json, docs/sim.md]; [I] the
    # OS2-64 shares the 4-column optics, so the same pattern. Beam gain spread 12 %: ⚠UNCONFIRMED, calibrated
    # so that rings show the banding of real BEVs.
    # Roof: [I] real K-Lane frames show the first ground ring straight ahead at 8.4-8.9 m (measured on
    # the published screenshots) with the road near z = -1.5 m; a level OS2-64 at 1.5-1.6 m puts it at 7.8 m,
    # and a higher mount or a pitch would move the road out of -1.5 m. So the lowest beams must be blocked
    # ahead: by the roof edge of the car the sensor sits on (0.17 m above it, 0.93 m behind its front edge),
    # which stops the three lowest beams straight ahead (elevation below -10.36 deg). ⚠UNCONFIRMED geometry.
    "os2-64": SensorModel(
        "os2-64",
        _uniform(11.25, -11.25, 64),
        columns=2048,
        max_range_m=240.0,
        beam_azimuth_offsets_deg=(2.07, 0.66, -0.71, -2.08),
        beam_gain_sigma=0.12,
        roof_clearance_m=0.17,
        roof_front_m=0.93,
        roof_rear_m=1.6,
        roof_half_width_m=0.75,
    ),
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
