"""Traffic of a sequence: vehicles moving in lanes, parked cars, oncoming traffic beyond a median."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from klane.sim.road import Road

# name: (length, width, height) ranges in metres (nuScenes means and Korean limits, docs/sim.md).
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
    s_amp: float = 0.0  # a slow oscillation of the position along s (a leader's breathing headway)
    s_period_s: float = 10.0
    s_phase: float = 0.0

    def s_at(self, t_s: float) -> float:
        """Position along s at time ``t_s``."""
        s = self.s0 + self.speed * t_s
        if self.s_amp:
            s += self.s_amp * np.sin(2 * np.pi * t_s / self.s_period_s + self.s_phase)
        return float(s)


def _vehicle_size(rng: np.random.Generator, kind: str) -> tuple[float, float, float]:
    """Length, width, height (m) of a vehicle of ``kind``, uniform within its VEHICLE_TYPES ranges."""
    (l0, l1), (w0, w1), (h0, h1) = VEHICLE_TYPES[kind]
    return rng.uniform(l0, l1), rng.uniform(w0, w1), rng.uniform(h0, h1)


# Traffic: real K-Lane urban frames nearly always show vehicles in the ROI, highway frames mostly,
# while only about 2 % of test frames have four or more occluded lines (occ4/5/6 = 128/41/3 of ~7.7k). So the
# ego nearly always follows a leader (often far enough that its shadow ends beyond the ROI), other lanes carry
# platoons (vehicles at car-following headways, platoons apart), and a few sequences are congested (queues in
# every lane: the rare occ5/occ6 frames). Headways: 1-3.5 s urban, 1-2.2 s highway (typical car following).
TRAFFIC_STATES = ("free", "platoons", "congested")
STATE_P_URBAN = (0.3, 0.7)  # free / platoons; congested sequences are planned (presets.KLANE_SEQUENCES)
STATE_P_HIGHWAY = (0.4, 0.6)
P_LEADER = {"urban": 0.98, "highway": 0.85}  # the ego lane has a leader ahead within the ROI
EGO_FRONT_M = 2.5  # sensor to the ego's front bumper
_COLOURS = (
    (0.9, 0.9, 0.9),
    (0.1, 0.1, 0.1),
    (0.5, 0.5, 0.52),
    (0.6, 0.1, 0.1),
    (0.15, 0.2, 0.45),
    (0.75, 0.75, 0.78),
)


def _new_vehicle(rng, kinds, probs, lane, s_rear, speed, **extra) -> Vehicle:
    kind = str(rng.choice(kinds, p=probs))
    length, width, height = _vehicle_size(rng, kind)
    colour = np.asarray(_COLOURS[int(rng.integers(0, len(_COLOURS)))], dtype=np.float64)
    return Vehicle(
        kind,
        lane,
        s_rear + length / 2,
        speed,
        length,
        width,
        height,
        float(rng.normal(0, 0.2)),
        colour,
        float(rng.uniform(0.1, 0.7)),
        **extra,
    )


def _platoon_stream(rng, lo, hi, urban, state, density):
    """Rear positions along a lane: platoons of 1-5 vehicles at car-following gaps, platoons further apart."""
    out = []
    s = lo + rng.uniform(0, 30)
    while s < hi:
        for _ in range(1 + int(rng.poisson(1.2))):
            out.append(s)
            gap = rng.uniform(7.0, 22.0) if urban else rng.uniform(18.0, 45.0)
            s += 5.0 + gap  # a typical vehicle length plus the gap (kept free of overlaps below)
        s += rng.exponential(60.0 if urban else 120.0) / density
    return out


def build_traffic(
    rng, road: Road, ego_lane: int, ego_s0: float, ego_speed: float, drive: float, state: str = ""
) -> tuple[str, list[Vehicle]]:
    """The sequence's traffic state (TRAFFIC_STATES) and its vehicles: every regular lane, moving at a lane
    speed, never overlapping each other or the ego."""
    urban = road.urban
    kinds = ["car", "suv", "truck", "bus"]
    probs = [0.6, 0.25, 0.09, 0.06] if urban else [0.5, 0.22, 0.2, 0.08]
    if not state:
        state = str(rng.choice(TRAFFIC_STATES[:2], p=STATE_P_URBAN if urban else STATE_P_HIGHWAY))
    if state not in TRAFFIC_STATES:
        raise ValueError(f"traffic state {state!r}; choose from {', '.join(TRAFFIC_STATES)}")
    density = rng.uniform(0.2, 0.55) if state != "free" else rng.uniform(0.15, 0.4)
    out: list[Vehicle] = []
    if state == "congested":
        out += _queue(rng, road, ego_lane, ego_s0, ego_speed, drive, kinds, probs)
    else:
        for lane in range(len(road.lines) - 1):
            if not road.lane_extra[lane]:
                out += _lane_stream(rng, road, lane, ego_lane, ego_s0, ego_speed, drive, state, density, kinds, probs)
    if urban and rng.random() < 0.45:
        out.extend(_parked(rng, ego_s0, drive, ego_in_right_lane=ego_lane == 0))
    if not urban:
        out.extend(_other_carriageway(rng, road, ego_s0, ego_speed, drive, kinds, probs, density))
    return state, out


def _lane_stream(rng, road: Road, lane, ego_lane, ego_s0, ego_speed, drive, state, density, kinds, probs):
    """One regular lane's vehicles over the whole sequence (free or busy traffic), never onto the ego."""
    urban = road.urban
    oncoming = lane not in road.ego_lanes
    if lane == ego_lane:
        speed = ego_speed
    else:
        rel = 2.5 if urban else 4.0
        speed = ego_speed + rng.uniform(-rel, rel) * (0.5 if state == "congested" else 1.0)
    if oncoming:
        speed = -rng.uniform(7.0, 14.0)
    # Cover the stretch from behind the ego to far ahead, over the whole sequence.
    lo = ego_s0 - 80.0 - abs(speed) * drive / max(ego_speed, 1.0)
    hi = ego_s0 + drive + 200.0 + abs(speed - ego_speed) * drive / max(ego_speed, 1.0)
    rears = _platoon_stream(rng, lo, hi, urban, state, density)
    out: list[Vehicle] = []
    if lane == ego_lane:
        # The leader: at a following headway ahead, its gap breathing slowly (never onto the ego or the
        # vehicle ahead of it); the rest of the lane's stream starts beyond it.
        rears = [r for r in rears if r + 14.0 < ego_s0 - 9.0]
        lead, s_front = _leader(rng, urban, lane, ego_s0, ego_speed, speed, kinds, probs)
        out += lead
        ahead = _platoon_stream(rng, s_front, hi, urban, state, density)
        rears += [s_front + (r - s_front) for r in ahead]
    end = -np.inf
    for r in rears:
        if r < end:
            continue
        if lane != ego_lane and rng.random() > density:
            continue
        v = _new_vehicle(rng, kinds, probs, lane, max(r, end), speed)
        if lane == ego_lane and v.s0 - v.length / 2 < ego_s0 + 7.0 and v.s0 + v.length / 2 > ego_s0 - 9.0:
            continue  # the ego itself is there
        out.append(v)
        end = v.s0 + v.length / 2 + 2.0
    return out


def _leader(rng, urban, lane, ego_s0, ego_speed, speed, kinds, probs) -> tuple[list[Vehicle], float]:
    """The ego lane's leader, if it has one (P_LEADER), and where the lane's stream ahead of the ego begins."""
    s_front = ego_s0 + EGO_FRONT_M
    if rng.random() >= P_LEADER["urban" if urban else "highway"]:
        return [], s_front + 45.0
    if urban:
        gap = float(np.clip(ego_speed * rng.uniform(0.8, 2.8), 6.0, 32.0))
    else:
        gap = float(np.clip(ego_speed * rng.uniform(0.8, 1.6), 12.0, 34.0))
    amp = min(0.25 * gap, 4.0)
    lead = _new_vehicle(
        rng,
        kinds,
        probs,
        lane,
        s_front + gap + amp,
        speed,
        s_amp=float(rng.uniform(0.3, 1.0) * amp),
        s_period_s=float(rng.uniform(8.0, 20.0)),
        s_phase=float(rng.uniform(0, 2 * np.pi)),
    )
    return [lead], lead.s0 + lead.length / 2 + 2.0 * amp


QUEUE_START_M = (38.0, 46.0)  # the queue's end ahead of the ego's front when the sequence starts
QUEUE_END_M = (4.0, 8.0)  # ... and when it ends: the ego has closed in on it
QUEUE_STAGGER_M = ((4.0, 7.0), (9.0, 13.0))  # queue ends this much further ahead per lane away from the ego


def _queue(rng, road: Road, ego_lane, ego_s0, ego_speed, drive, kinds, probs) -> list[Vehicle]:
    """A congested sequence: the ego closes in on queues that fill every lane, its own direction and oncoming.

    The queues' ends are staggered by lane
    (QUEUE_STAGGER_M per lane away from the ego's, one side nearer than the other), so the occluded lines add up one by one as the ego
    closes in: occ2 when only its leader is near, occ5/occ6 only in the last stretch, when every lane's queue
    is close. The queue ahead creeps at the speed that brings its end from QUEUE_START_M to QUEUE_END_M over
    the sequence, whatever its length; the oncoming queue all but stands (it is reached at the end too).
    """
    urban = road.urban
    duration = max(drive / max(ego_speed, 0.1), 1.0)
    end = rng.uniform(*QUEUE_END_M)
    start = min(rng.uniform(*QUEUE_START_M), end + ego_speed * duration)
    speed = ego_speed - (start - end) / duration
    hi = ego_s0 + drive + 200.0
    out = []
    # One side's queues end nearer than the other's (QUEUE_STAGGER_M: near side, far side), so its outer line is
    # occluded first: occ5 comes before occ6 instead of both outer lines at once.
    near_right = bool(rng.random() < 0.5)
    for lane in range(len(road.lines) - 1):
        if road.lane_extra[lane]:
            continue
        stagger = QUEUE_STAGGER_M[0 if (lane < ego_lane) == near_right else 1]
        if lane in road.ego_lanes:
            v_lane = speed
            s = ego_s0 + EGO_FRONT_M + start + rng.uniform(*stagger) * abs(lane - ego_lane)
        else:
            v_lane = -rng.uniform(0.2, 1.0)
            off = rng.uniform(*stagger) * abs(lane - ego_lane)
            s = ego_s0 + EGO_FRONT_M + end + off + (ego_speed - v_lane) * duration
        first = True
        while s < hi:
            v = _new_vehicle(rng, kinds, probs, lane, s, v_lane)
            if rng.random() < (0.85 if urban else 0.75) or first:
                out.append(v)
            first = False
            s += v.length + (rng.uniform(2.0, 6.0) if urban else rng.uniform(5.0, 15.0))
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


def _parked(rng: np.random.Generator, ego_s0: float, drive: float, ego_in_right_lane: bool = False) -> list[Vehicle]:
    """Cars parked half on the kerb along the right edge: they hide stretches of the right edge line.

    A car's left side is 0.35-0.7 m inside the right lane, so the edge line is well under the body (a line
    within ~0.2 m of the body's side would be seen or not depending on single rays through the 0.22 m ground
    clearance); when the ego drives in that lane, the cars stand 0.3-0.5 m outside the line instead.
    """
    out = []
    s = ego_s0 - 60.0 + rng.uniform(0, 10)
    while s < ego_s0 + drive + 120.0:
        kind = "car" if rng.random() < 0.75 else "suv"
        length, width, height = _vehicle_size(rng, kind)
        if rng.random() < 0.6:
            colour = rng.choice([[0.9, 0.9, 0.9], [0.1, 0.1, 0.1], [0.5, 0.5, 0.52], [0.15, 0.2, 0.45]])
            inside = -rng.uniform(0.3, 0.5) if ego_in_right_lane else rng.uniform(0.35, 0.7)
            d = inside - width / 2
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
        s += length + rng.uniform(1.0, 25.0)
    return out
