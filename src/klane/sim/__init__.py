"""K-Lane-Sim: a deterministic, physically grounded generator of K-Lane datasets (no torch).

Public API:
- ``generate(out_dir, frames, seed, preset="small"|"klane", workers=1, pcd_format="ascii", camera=True,
  sensor="os2-64", overwrite=False, progress=False, test_split="frames"|"drives", frame_gap=None|(value, "s"|"m"),
  drive_frames=100, test_fraction=0.5, lean=False, append=False, road="steady"|"changing") -> Path``: write a
  complete tree (``klane synth``), or add drives to one (``append``).
- ``SENSORS: dict[str, SensorModel]``; ``SensorModel`` (beam elevations, columns, height, noise, drops).

Per-frame API (used by tests and notebooks):
- ``plan_dataset(frames, seed, preset, test_split, frame_gap, drive_frames, test_fraction, road=...) ->
  list[SequencePlan]`` (the drives: conditions, time strings, test frames);
- ``build_world(world_rng(seed, seq), plan.spec) -> World`` (road, surroundings, traffic of a sequence);
- ``simulate_frame(world, plan, frame, seed, sensor, camera=True, keep_scan=False) -> FrameResult`` with
  ``.points`` (dict of float64/uint16 columns, beam-major organised, zeros for no return), ``.truth``
  (``LaneTruth``: ``polylines`` {lane id: (N, 2) x, y}, ``occluded`` {id: shadowed metres}, ``radius_m``,
  ``merging``), ``.conditions`` and ``.camera`` ((1200, 1920, 3) uint8); ``keep_scan=True`` keeps
  ``.scan`` (hits, materials, returned mask) for physics checks;
- ``write_frame(result, root, pcd_format, overwrite)``;
- ``planned_test_descriptions(frames, seed, preset, sensor) -> list[TestDescription]``: the
  description_frames_test.txt lines generate would write, without the scans (occlusion figures of big plans).
"""

from klane.sim.generate import (
    FrameResult,
    generate,
    planned_test_descriptions,
    simulate_frame,
    world_rng,
    write_frame,
)
from klane.sim.presets import PRESETS, SequencePlan, plan_dataset
from klane.sim.sensor import SENSORS, SensorModel, get_sensor
from klane.sim.truth import LaneTruth
from klane.sim.world import World, build_world

__all__ = [
    "PRESETS",
    "SENSORS",
    "FrameResult",
    "LaneTruth",
    "SensorModel",
    "SequencePlan",
    "World",
    "build_world",
    "generate",
    "get_sensor",
    "plan_dataset",
    "planned_test_descriptions",
    "simulate_frame",
    "world_rng",
    "write_frame",
]
