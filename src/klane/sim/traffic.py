"""Traffic of a sequence: vehicles moving in lanes, parked cars, oncoming traffic beyond a median."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from klane.sim.road import Road

# name: (length, width, height) ranges in metres (nuScenes means and Korean limits, sim-facts.md section 4).
VEHICLE_TYPES = {
    "car": ((4.3, 4.9), (1.75, 1.95), (1.4, 1.55)),
    "suv": ((4.6, 5.0), (1.85, 2.0), (1.65, 1.85)),
    "truck": ((6.5, 10.0), (2.3, 2.5), (2.8, 3.6)),
    "bus": ((10.5, 12.0), (2.45, 2.5), (3.2, 3.5)),
}


@dataclass
class Vehicle:
    kind: str
    lane: int
    s0: float
    speed: float  # along +s (negative for oncoming traffic)
    length: float
    width: float
    height: float
    d_offset: float
    colour: np.ndarray
    rho: float
    fixed_d: tuple[int, float] | None = None  # (line index, offset): drive/park at that offset from a line


def _vehicle_size(rng: np.random.Generator, kind: str) -> tuple[float, float, float]:
    """Length, width, height (m) of a vehicle of ``kind``, uniform within its VEHICLE_TYPES ranges."""
    (l0, l1), (w0, w1), (h0, h1) = VEHICLE_TYPES[kind]
    return rng.uniform(l0, l1), rng.uniform(w0, w1), rng.uniform(h0, h1)


def build_traffic(rng, road: Road, ego_lane: int, ego_s0: float, ego_speed: float, drive: float) -> list[Vehicle]:
    """Vehicles in every regular lane, moving at a lane speed, never overlapping each other or the ego."""
    urban = road.urban
    kinds = ["car", "suv", "truck", "bus"]
    probs = [0.6, 0.25, 0.09, 0.06] if urban else [0.5, 0.22, 0.2, 0.08]
    density = rng.uniform(0.1, 0.6)  # how busy this sequence is
    out: list[Vehicle] = []
    n_lanes = len(road.lines) - 1
    for lane in range(n_lanes):
        if road.lane_extra[lane]:
            continue
        oncoming = lane not in road.ego_lanes
        if lane == ego_lane:
            speed = ego_speed
        else:
            speed = ego_speed + rng.uniform(-4.0, 4.0)
        if oncoming:
            speed = -rng.uniform(7.0, 14.0)
        # Cover the stretch from behind the ego to far ahead, over the whole sequence.
        lo = ego_s0 - 80.0 - abs(speed) * drive / max(ego_speed, 1.0)
        hi = ego_s0 + drive + 200.0 + abs(speed - ego_speed) * drive / max(ego_speed, 1.0)
        s = lo + rng.uniform(0, 20)
        while s < hi:
            kind = str(rng.choice(kinds, p=probs))
            length, width, height = _vehicle_size(rng, kind)
            centre = s + length / 2
            keep = True
            if lane == ego_lane and centre - length / 2 < ego_s0 + 7.0 and centre + length / 2 > ego_s0 - 9.0:
                keep = False  # the ego itself is there
            if keep and rng.random() < density:
                colour = rng.choice(
                    [
                        [0.9, 0.9, 0.9],
                        [0.1, 0.1, 0.1],
                        [0.5, 0.5, 0.52],
                        [0.6, 0.1, 0.1],
                        [0.15, 0.2, 0.45],
                        [0.75, 0.75, 0.78],
                    ]
                )
                out.append(
                    Vehicle(
                        kind,
                        lane,
                        centre,
                        speed,
                        length,
                        width,
                        height,
                        float(rng.normal(0, 0.2)),
                        np.asarray(colour, dtype=np.float64),
                        float(rng.uniform(0.1, 0.7)),
                    )
                )
            gap = rng.uniform(8, 35) if urban else rng.uniform(20, 80)
            s += length + gap
    if urban and rng.random() < 0.45:
        out.extend(_parked(rng, ego_s0, drive))
    if not urban:
        out.extend(_other_carriageway(rng, road, ego_s0, ego_speed, drive, kinds, probs, density))
    return out


def _other_carriageway(rng, road: Road, ego_s0, ego_speed, drive, kinds, probs, density) -> list[Vehicle]:
    """Oncoming highway traffic beyond the median barrier (seen over it; its lines are not labelled)."""
    out = []
    left = len(road.lines) - 1
    for k in range(int(rng.integers(2, 4))):
        d = 2.2 + 3.6 * (k + 0.5)
        speed = -rng.uniform(20.0, 28.0)
        s = ego_s0 - 100.0 + rng.uniform(0, 30)
        hi = ego_s0 + drive + 250.0 + abs(speed) * drive / max(ego_speed, 1.0)
        while s < hi:
            kind = str(rng.choice(kinds, p=probs))
            length, width, height = _vehicle_size(rng, kind)
            if rng.random() < density:
                colour = rng.choice([[0.9, 0.9, 0.9], [0.1, 0.1, 0.1], [0.5, 0.5, 0.52], [0.6, 0.1, 0.1]])
                out.append(
                    Vehicle(
                        kind,
                        left - 1,
                        s + length / 2,
                        speed,
                        length,
                        width,
                        height,
                        0.0,
                        np.asarray(colour, dtype=np.float64),
                        float(rng.uniform(0.1, 0.7)),
                        fixed_d=(left, d),
                    )
                )
            s += length + rng.uniform(25, 90)
    return out


def _parked(rng: np.random.Generator, ego_s0: float, drive: float) -> list[Vehicle]:
    """Cars parked half on the kerb along the right edge: they hide stretches of the right edge line."""
    out = []
    s = ego_s0 - 60.0 + rng.uniform(0, 10)
    while s < ego_s0 + drive + 120.0:
        kind = "car" if rng.random() < 0.75 else "suv"
        length, width, height = _vehicle_size(rng, kind)
        if rng.random() < 0.6:
            colour = rng.choice([[0.9, 0.9, 0.9], [0.1, 0.1, 0.1], [0.5, 0.5, 0.52], [0.15, 0.2, 0.45]])
            # Left side at most 0.3 m inside the lane: out of the ego's path.
            d = rng.uniform(0.0, 0.3) - width / 2
            out.append(
                Vehicle(
                    kind,
                    0,
                    s + length / 2,
                    0.0,
                    length,
                    width,
                    height,
                    0.0,
                    np.asarray(colour, dtype=np.float64),
                    float(rng.uniform(0.1, 0.7)),
                    fixed_d=(0, d),
                )
            )
        s += length + rng.uniform(0.8, 12.0)
    return out
