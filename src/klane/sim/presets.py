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


def plan_dataset(frames: int, seed: int, preset: str = "small") -> list[SequencePlan]:
    """Sequences of a dataset of ``frames`` frames (deterministic in ``seed``)."""
    if frames < 1:
        raise ValueError(f"--frames {frames}: need at least 1 frame")
    if frames > MAX_FRAMES:
        raise ValueError(
            f"--frames {frames}: more than the limit of {MAX_FRAMES} (K-Lane has 15382 frames; a K-Lane time string "
            "holds 10^6 seconds of 10 Hz frames)"
        )
    if preset == "klane":
        weights = np.array([w for _, _, w, _ in KLANE_SEQUENCES])
        counts = _split_counts(frames, weights)
        kinds = [(u, n, traffic) for u, n, _, traffic in KLANE_SEQUENCES]
    elif preset == "small":
        n_seq = int(np.ceil(frames / SMALL_SEQUENCE_FRAMES))
        counts = _split_counts(frames, np.ones(n_seq))
        kinds = [(*SMALL_CYCLE[i % len(SMALL_CYCLE)], "") for i in range(n_seq)]
    else:
        raise ValueError(f"unknown preset {preset!r}; choose from {', '.join(PRESETS)}")
    plans = []
    t0 = 100.0
    index = 0
    for (urban, night, traffic), n in zip(kinds, counts):
        if n == 0:
            continue
        index += 1
        rng = np.random.default_rng(np.random.SeedSequence([seed, index, 0, 1]))
        t0 += rng.uniform(20.0, 200.0)
        times = t0 + FRAME_DT_S * np.arange(n) + rng.normal(0.0, 0.002, n)
        ts = tuple(_ts_string(t) for t in times)
        t0 = float(times[-1]) + 1.0
        if t0 >= MAX_TS_SECONDS:
            raise ValueError(
                f"--frames {frames}: too many for --preset {preset}: its time strings would pass K-Lane's 6 digits "
                f"of seconds after {sum(p.spec.frames for p in plans)} frames"
            )
        # About half of every sequence goes to test, interleaved (K-Lane's split is frame-wise).
        test = np.zeros(n, bool)
        test[rng.permutation(n)[: n // 2 + (n % 2) * int(rng.integers(0, 2))]] = True
        spec = SequenceSpec(
            index=index, urban=urban, night=night, frames=n, ts_start_s=float(times[0]), traffic=traffic
        )
        plans.append(SequencePlan(spec=spec, ts=ts, test=tuple(bool(v) for v in test)))
    return plans
