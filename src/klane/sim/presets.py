"""Dataset plans: which sequences, their conditions, frame counts, time strings and test frames."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from klane.sim.world import FRAME_DT_S, SequenceSpec

# K-Lane: 15 sequences of urban and highway driving by day and by night. Our composition (the exact
# per-sequence mix is not published in the spec): 9 urban (5 day, 4 night) and 6 highway (3 day, 3 night),
# with relative lengths as uneven as real recordings.
# One urban sequence is a congested queue on a wide road (traffic.TRAFFIC_STATES): K-Lane's rare occ5/occ6
# frames (41 and 3 of ~7.7k test frames) need vehicles close by in nearly every lane; the other sequences
# draw free or platooning traffic.
KLANE_SEQUENCES: tuple[tuple[bool, bool, float, str], ...] = (
    # (urban, night, relative length, traffic state or "" to draw)
    (True, False, 1.2, ""),
    (True, False, 0.9, ""),
    (False, False, 1.1, ""),
    (True, True, 1.0, ""),
    (False, True, 0.8, ""),
    (True, False, 0.7, ""),
    (True, True, 1.3, ""),
    (False, False, 0.9, ""),
    (True, False, 0.8, "congested"),
    (False, True, 1.2, ""),
    (True, True, 0.8, ""),
    (False, False, 1.0, ""),
    (True, False, 1.1, ""),
    (True, True, 0.9, ""),
    (False, True, 1.0, ""),
)
# small: short sequences cycling through the four (urban/highway x day/night) combinations.
SMALL_CYCLE: tuple[tuple[bool, bool], ...] = ((True, False), (False, False), (True, True), (False, True))
SMALL_SEQUENCE_FRAMES = 6
PRESETS = ("klane", "small")
TEST_SPLITS = ("frames", "drives")
ROADS = ("steady", "changing")
# The klane preset's drives hold at most this many frames by default (--drive-frames): a group of the mix that gets
# more frames is driven as several drives (sequences), so that a big tree holds many roads, not 15 long ones.
# 100 keeps every tree up to about 1100 frames as it was (15 sequences).
DEFAULT_DRIVE_FRAMES = 100
MAX_FRAME_GAP_S = 60.0
MAX_FRAME_GAP_M = 500.0
MAX_FRAMES = 1_000_000  # 65x K-Lane; checked before anything is allocated (--frames 10**12 asked for 608 GiB)
MAX_TS_SECONDS = 1_000_000  # a K-Lane time string: 6 digits of seconds, 9 of nanoseconds


@dataclass(frozen=True)
class SequencePlan:
    spec: SequenceSpec
    ts: tuple[str, ...]  # per frame, 15 digits
    test: tuple[bool, ...]  # per frame

    @property
    def name(self) -> str:
        return f"seq_{self.spec.index}"


def _split_counts(total: int, weights: np.ndarray) -> list[int]:
    """Largest-remainder apportionment of ``total`` frames over ``weights``."""
    raw = total * weights / weights.sum()
    counts = np.floor(raw).astype(int)
    rest = total - counts.sum()
    order = np.argsort(-(raw - counts), kind="stable")
    counts[order[:rest]] += 1
    return counts.tolist()


def _ts_string(t_s: float) -> str:
    sec = int(np.floor(t_s))
    ns = round((t_s - sec) * 1e9)
    if ns >= 1_000_000_000:
        sec, ns = sec + 1, ns - 1_000_000_000
    return f"{sec:06d}{ns:09d}"


def parse_frame_gap(text: str) -> tuple[float, str]:
    """``--frame-gap``: "0.1", "2s" (seconds between a drive's frames) or "15m" (metres driven between them)."""
    raw = str(text).strip().lower()
    unit = "m" if raw.endswith("m") else "s"
    number = raw[:-1] if raw.endswith(("m", "s")) else raw
    try:
        value = float(number)
    except ValueError:
        raise ValueError(f"--frame-gap {text!r}: expected seconds (0.5, 2s) or metres (15m)") from None
    limit = MAX_FRAME_GAP_M if unit == "m" else MAX_FRAME_GAP_S
    if not (0 < value <= limit):
        raise ValueError(f"--frame-gap {text!r}: expected more than 0 and at most {limit:g} {unit}")
    return value, unit


def drive_speed(seed: int, spec: SequenceSpec) -> float:
    """The ego speed (m/s) build_world draws for this drive (the first draw of its world stream)."""
    from klane.sim.world import ego_speed_draw

    return ego_speed_draw(np.random.default_rng(np.random.SeedSequence([seed, spec.index, 0, 0])), spec)


def _drive_counts(counts: list[int], drive_frames: int | None) -> list[list[int]]:
    """Each group's frames split over drives of at most ``drive_frames`` frames (None: one drive a group)."""
    out = []
    for n in counts:
        k = 1 if drive_frames is None or n <= drive_frames else int(np.ceil(n / drive_frames))
        out.append(_split_counts(n, np.ones(k)) if k > 1 else [n])
    return out


def _kinds_and_counts(frames: int, preset: str, drive_frames: int | None) -> tuple[list, list[int]]:
    """The drives of a plan: their (urban, night, traffic) and frame counts, in sequence order."""
    if preset == "klane":
        weights = np.array([w for _, _, w, _ in KLANE_SEQUENCES])
        groups = _drive_counts(_split_counts(frames, weights), drive_frames)
        # drives in turn through the groups (group 1's first drive, group 2's first, ..., then the second ones):
        # a tree of up to 15 drives per round keeps K-Lane's mix at any size
        rounds = max(len(g) for g in groups)
        kinds, counts = [], []
        for r in range(rounds):
            for (u, n, _, traffic), g in zip(KLANE_SEQUENCES, groups):
                if r < len(g):
                    kinds.append((u, n, traffic))
                    counts.append(g[r])
    elif preset == "small":
        per_drive = min(SMALL_SEQUENCE_FRAMES, drive_frames or SMALL_SEQUENCE_FRAMES)
        n_seq = int(np.ceil(frames / per_drive))
        counts = _split_counts(frames, np.ones(n_seq))
        kinds = [(*SMALL_CYCLE[i % len(SMALL_CYCLE)], "") for i in range(n_seq)]
    else:
        raise ValueError(f"unknown preset {preset!r}; choose from {', '.join(PRESETS)}")
    return kinds, counts


def _check_plan_options(test_split: str, test_fraction: float, drive_frames: int | None) -> None:
    if test_split not in TEST_SPLITS:
        raise ValueError(f"--test-split {test_split!r}; choose from {', '.join(TEST_SPLITS)}")
    if not (0.0 < test_fraction < 1.0):
        raise ValueError(f"--test-fraction {test_fraction}: expected a number between 0 and 1")
    if drive_frames is not None and drive_frames < 1:
        raise ValueError(f"--drive-frames {drive_frames}: need at least 1")


def plan_dataset(
    frames: int,
    seed: int,
    preset: str = "small",
    test_split: str = "frames",
    frame_gap: tuple[float, str] | None = None,
    drive_frames: int | None = DEFAULT_DRIVE_FRAMES,
    test_fraction: float = 0.5,
    first_index: int = 1,
    t_start_s: float = 100.0,
    road: str = "steady",
) -> list[SequencePlan]:
    """Sequences (drives) of a dataset of ``frames`` frames (deterministic in ``seed``).

    Args:
        test_split: "frames": about ``test_fraction`` of every drive's frames are test frames, interleaved (K-Lane's
            own split); "drives": whole drives are held out, about ``test_fraction`` of the frames.
        frame_gap: (value, "s" or "m") between a drive's consecutive frames; None: 0.1 s (10 Hz).
        drive_frames: the most frames a drive holds (klane: a group with more is driven as several; small: its
            drives of 6 frames are shorter when this is less).
        first_index, t_start_s: the first sequence number and where the time strings start (``--append``).
        road: "steady" (one lane layout a drive) or "changing" (widths, lane count, line styles and junction areas
            change along each drive: klane.sim.road.RoadSpec.changing).
    """
    if road not in ROADS:
        raise ValueError(f"--road {road!r}; choose from {', '.join(ROADS)}")
    _check_plan_options(test_split, test_fraction, drive_frames)
    if frames < 1:
        raise ValueError(f"--frames {frames}: need at least 1 frame")
    if frames > MAX_FRAMES:
        raise ValueError(
            f"--frames {frames}: more than the limit of {MAX_FRAMES} (K-Lane has 15382 frames; a K-Lane time string "
            "holds 10^6 seconds of 10 Hz frames)"
        )
    kinds, counts = _kinds_and_counts(frames, preset, drive_frames)
    plans = []
    t0 = t_start_s
    index = first_index - 1
    for (urban, night, traffic), n in zip(kinds, counts):
        if n == 0:
            continue
        index += 1
        rng = np.random.default_rng(np.random.SeedSequence([seed, index, 0, 1]))
        t0 += rng.uniform(20.0, 200.0)
        dt = FRAME_DT_S
        if frame_gap is not None:
            probe = SequenceSpec(index=index, urban=urban, night=night, frames=n, ts_start_s=0.0, traffic=traffic)
            dt = frame_gap[0] if frame_gap[1] == "s" else frame_gap[0] / drive_speed(seed, probe)
        times = t0 + dt * np.arange(n) + rng.normal(0.0, 0.002, n)
        ts = tuple(_ts_string(t) for t in times)
        t0 = float(times[-1]) + 1.0
        if t0 >= MAX_TS_SECONDS:
            raise ValueError(
                f"--frames {frames}: too many for --preset {preset}: its time strings would pass K-Lane's 6 digits "
                f"of seconds after {sum(p.spec.frames for p in plans)} frames"
            )
        # About half of every sequence goes to test, interleaved (K-Lane's split is frame-wise).
        test = np.zeros(n, bool)
        if test_fraction == 0.5:  # the draws of every tree before --test-fraction
            test[rng.permutation(n)[: n // 2 + (n % 2) * int(rng.integers(0, 2))]] = True
        else:
            share = n * test_fraction
            test[rng.permutation(n)[: int(share) + int(rng.random() < share - int(share))]] = True
        spec = SequenceSpec(
            index=index,
            urban=urban,
            night=night,
            frames=n,
            ts_start_s=float(times[0]),
            traffic=traffic,
            frame_dt_s=dt,
            road=road,
        )
        plans.append(SequencePlan(spec=spec, ts=ts, test=tuple(bool(v) for v in test)))
    if test_split == "drives":
        plans = _hold_out_drives(plans, seed, test_fraction)
    return plans


def _hold_out_drives(plans: list[SequencePlan], seed: int, test_fraction: float) -> list[SequencePlan]:
    """Whole drives as test drives: in a seeded order, drives join the test split while its frames stay within
    ``test_fraction`` of the tree's (at least one test drive and one train drive when there are two or more)."""
    if len(plans) < 2:
        raise ValueError(
            f"--test-split drives needs at least 2 drives; this plan has {len(plans)} (give more --frames, or "
            "a smaller --drive-frames)"
        )
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0, 2, 0]))
    total = sum(p.spec.frames for p in plans)
    held, n_test = set(), 0
    for i in rng.permutation(len(plans)):
        n = plans[i].spec.frames
        if not held or (n_test + n <= test_fraction * total and len(held) < len(plans) - 1):
            held.add(int(i))
            n_test += n
    return [SequencePlan(spec=p.spec, ts=p.ts, test=(i in held,) * p.spec.frames) for i, p in enumerate(plans)]
