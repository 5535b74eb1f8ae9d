"""Write a complete K-Lane tree: plan the sequences, simulate every frame (in processes), write atomically."""

from __future__ import annotations

import logging
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import klane
from klane import constants as C
from klane import io as kio
from klane.constants import POINTS_PER_FRAME
from klane.io.pcd import ascii_value, encode_ascii_pcd, encode_pcd
from klane.io.sensor import SensorSpec, read_sensor, write_sensor
from klane.outputs import StagedSwap, probe_writable, staging_beside
from klane.sim.camera import IMAGE_H, IMAGE_W, draw_calibration, encode_jpeg, render_camera
from klane.sim.egomotion import write_sim_poses
from klane.sim.lidar import simulate_scan
from klane.sim.presets import DEFAULT_DRIVE_FRAMES, SequencePlan, plan_dataset
from klane.sim.scene import frame_scene
from klane.sim.sensor import SensorModel, get_sensor
from klane.sim.truth import LaneTruth, lane_truth
from klane.sim.world import World, build_world
from klane.workers import run_tasks

log = logging.getLogger(__name__)


@dataclass
class FrameResult:
    """Everything simulated for one frame (in memory)."""

    seq: str
    ts: str
    test: bool
    points: dict[str, np.ndarray]  # x, y, z, intensity (float64 as an ascii reader parses them), reflectivity
    raw: np.ndarray  # (N,) structured float32/uint16 points as written
    truth: LaneTruth
    conditions: tuple[str, ...]
    camera: np.ndarray | None  # (1200, 1920, 3) uint8
    scan: object = None


def world_rng(seed: int, seq_index: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([seed, seq_index, 0, 0]))


def frame_rng(seed: int, seq_index: int, frame: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([seed, seq_index, 1, frame]))


def calib_rng(seed: int, seq_index: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([seed, seq_index, 0, 2]))


def _file_points(raw: np.ndarray, pcd_format: str) -> dict[str, np.ndarray]:
    """The columns exactly as a reader of the written .pcd gets them (float64 for ascii, float32 for binary)."""
    out = {}
    for name in ("x", "y", "z", "intensity"):
        col = raw[name].astype(np.float32)
        out[name] = ascii_value(col) if pcd_format == "ascii" else col
    out["reflectivity"] = raw["reflectivity"].astype(np.uint16)
    return out


def _clean_raw(pts: np.ndarray) -> np.ndarray:
    """Round to the sensor's resolution (0.1 mm, 0.1 photon) and turn -0.0 into 0.0."""
    out = pts.copy()
    for name, decimals in (("x", 4), ("y", 4), ("z", 4), ("intensity", 1)):
        out[name] = np.round(pts[name].astype(np.float64), decimals) + 0.0
    return out


def simulate_frame(
    world: World,
    plan: SequencePlan,
    frame: int,
    seed: int,
    sensor: SensorModel,
    camera: bool = True,
    keep_scan: bool = False,
) -> FrameResult:
    """Simulate frame ``frame`` of a sequence: the scan, the labels, conditions and (optionally) the camera."""
    rng = frame_rng(seed, plan.spec.index, frame)
    scene = frame_scene(world, frame, rng)
    scan = simulate_scan(scene, sensor, rng, daylight=not plan.spec.night)
    truth = lane_truth(scene, sensor)
    raw = _clean_raw(scan.points)
    img = None
    if camera:
        calib = draw_calibration(calib_rng(seed, plan.spec.index))
        img = render_camera(scene, calib, plan.spec.night, rng)
    return FrameResult(
        seq=plan.name,
        ts=plan.ts[frame],
        test=plan.test[frame],
        points=_file_points(raw, "ascii"),
        raw=raw,
        truth=truth,
        conditions=truth.conditions(plan.spec.urban, plan.spec.night),
        camera=img,
        scan=scan if keep_scan else None,
    )


def planned_test_descriptions(
    frames: int, seed: int, preset: str = "klane", sensor: str | SensorModel = "os2-64"
) -> list:
    """The lines of description_frames_test.txt that :func:`generate` writes for these arguments, without the
    scans: every test frame's labels, conditions and ray-measured occlusion, in the order generate writes them.

    For figures over many frames (occlusion levels of a 1000-frame plan) at a fraction of generation's cost.
    """
    from klane import io as kio

    sensor_model = get_sensor(sensor)
    out = []
    for plan in plan_dataset(frames, seed, preset):
        world = build_world(world_rng(seed, plan.spec.index), plan.spec)
        for i in range(plan.spec.frames):
            if not plan.test[i]:
                continue
            scene = frame_scene(world, i, frame_rng(seed, plan.spec.index, i))  # the scan's draws come after
            truth = lane_truth(scene, sensor_model)
            cond = truth.conditions(plan.spec.urban, plan.spec.night)
            out.append(kio.TestDescription(ts=plan.ts[i], num_lanes=len(truth.polylines), conditions=cond))
    return out


# --- workers -----------------------------------------------------------------------------------------
_WORLDS: dict[tuple[int, object], World] = {}


def _world(seed: int, plan: SequencePlan) -> World:
    key = (seed, plan.spec)  # the spec (frames, conditions) shapes the world too
    if key not in _WORLDS:
        if len(_WORLDS) > 2:
            _WORLDS.clear()
        _WORLDS[key] = build_world(world_rng(seed, plan.spec.index), plan.spec)
    return _WORLDS[key]


@dataclass(frozen=True)
class _Task:
    root: str
    plan: SequencePlan
    frame: int
    seed: int
    sensor: SensorModel
    camera: bool
    pcd_format: str
    overwrite: bool
    lean: bool = False


def write_frame(
    result: FrameResult,
    root: Path,
    pcd_format: str = "ascii",
    overwrite: bool = False,
    columns: int = 2048,
    derived: bool = True,
) -> None:
    """Write every file of a simulated frame through klane.io's writers.

    The .pcd is organised like the Ouster driver's cloud: WIDTH = columns, HEIGHT = beams, beam-major.
    ``derived=False`` leaves out what is computed from the cloud, the 18 MB pillar tensor (bev_tensor) and the
    2 MB BEV image, as a lean tree's train frame does.
    """
    from klane import io as kio
    from klane.geometry.bev import bev_image_raster, pillarize
    from klane.geometry.labels import rasterize_polylines, render_label_image

    paths = kio.frame_paths(root, result.seq, result.ts, "test" if result.test else "train")
    raw = result.raw
    beams = len(raw) // columns if columns and len(raw) % columns == 0 else 1
    width = len(raw) // beams
    # Derived files from the values a reader of that .pcd gets, so that they match a re-derivation exactly
    # (ASCII: the float64 of the printed text, which the encoder computes on the way).
    if pcd_format == "ascii":
        pcd, read_back = encode_ascii_pcd(raw, width=width, height=beams)
        points = {name: read_back[name] for name in ("x", "y", "z", "intensity", "reflectivity")}
    else:
        pcd, points = encode_pcd(raw, data=pcd_format, width=width, height=beams), _file_points(raw, pcd_format)
    kio.atomic_write_bytes(paths["pc"], pcd, overwrite=True)
    if derived:
        tensor, indices = pillarize(points)
        kio.write_pillars(paths["bev_tensor"], tensor, indices, overwrite=True)
        kio.write_bev_image(paths["bev_image"], bev_image_raster(points), overwrite=True)
    polylines = result.truth.polylines
    kio.write_label(paths["label"], rasterize_polylines(polylines), overwrite=overwrite)
    kio.write_bev_image_label(paths["bev_image_label"], render_label_image(polylines), overwrite=overwrite)
    if result.camera is not None:
        kio.atomic_write_bytes(paths["frontal_img"], encode_jpeg(result.camera), overwrite=True)


def _run_task(task: _Task) -> tuple[str, str, bool, int, tuple[str, ...]]:
    world = _world(task.seed, task.plan)
    res = simulate_frame(world, task.plan, task.frame, task.seed, task.sensor, camera=task.camera)
    # a lean tree keeps the test frames' pillars: the published test loader finds a test frame's sequence by them
    derived = not task.lean or res.test
    write_frame(res, Path(task.root), task.pcd_format, task.overwrite, columns=task.sensor.columns, derived=derived)
    return res.seq, res.ts, res.test, len(res.truth.polylines), res.conditions


# --- the dataset ---------------------------------------------------------------------------------------
WRITER = f"klane synth {klane.__version__}"
# The parts of OUT that make up a K-Lane tree: what --overwrite replaces (anything else in OUT is left alone).
TREE_PARTS = ("train", "test", kio.TEST_DESCRIPTIONS)


def _foreign_files(root: Path) -> list[Path]:
    """Files of the K-Lane tree at ``root`` that klane did not write (or that changed since it did).

    Without a manifest (a real K-Lane tree, a tree from klane 0.1), every file counts as foreign.
    """
    manifest = kio.read_manifest(root)
    found: list[Path] = []
    for part in TREE_PARTS:
        path = root / part
        if path.is_file():
            if manifest is None or not manifest.unchanged(path):
                found.append(path)
        elif path.is_dir():
            if manifest is None:
                found += sorted(p for p in path.rglob("*") if not p.is_dir())
            else:
                found += manifest.not_written_by_klane(part)
    return found


def _mark_incomplete(swap: StagedSwap) -> None:
    """Before the new parts move in: OUT's manifest becomes the new tree's, marked incomplete (a rename keeps size
    and mtime, so the staging manifest's entries hold), so a kill during the swap is reported by ``klane check``."""
    new = kio.read_manifest(swap.staging)
    kio.Manifest(root=swap.home, writer=WRITER, started=new.started, files=dict(new.files)).save()


def _mark_complete(swap: StagedSwap) -> None:
    kio.read_manifest(swap.home).finish()


def tree_swap(out: str | os.PathLike) -> StagedSwap:
    """How ``--overwrite`` replaces OUT's tree: built in ``.<name>.klane-synth-new`` beside OUT, swapped in whole."""
    return StagedSwap(out, staging_beside(out, "synth"), WRITER, begin=_mark_incomplete, commit=_mark_complete)


def _prepare_out_dir(out: Path, overwrite: bool) -> StagedSwap | None:
    """Check OUT and say where to build: OUT itself (empty or new: None) or a staging folder beside it (--overwrite).

    What an interrupted run left beside OUT is finished or removed first (:meth:`StagedSwap.recover`).

    Raises:
        FileExistsError: OUT is not a folder, or is not empty and ``overwrite`` is False.
        ValueError: --overwrite would delete a file klane did not write (named), or the manifest is bad; another
            synth is building there.
        ValueError: OUT (or where it would go) is not writable.
    """
    if out.exists() and not out.is_dir():
        raise FileExistsError(f"{out}: exists and is not a directory")
    swap = tree_swap(out)
    swap.recover()
    if not (out.is_dir() and any(out.iterdir())):
        probe_writable(out, "OUT")
        return None
    if not overwrite:
        raise FileExistsError(f"{out}: directory is not empty; pass --overwrite to replace its K-Lane tree")
    foreign = _foreign_files(out)
    if foreign:
        more = f" (and {len(foreign) - 1} more)" if len(foreign) > 1 else ""
        raise ValueError(
            f"{foreign[0]}: not written by klane (not listed unchanged in {out / kio.MANIFEST_NAME}){more}; "
            "--overwrite never deletes such files: move them out of the tree first"
        )
    probe_writable(out, "OUT")
    probe_writable(Path(os.path.abspath(out)).parent, "OUT", out)  # the new tree is built beside it
    swap.start(TREE_PARTS)
    return swap


# The files of a frame whose size does not depend on the scene: pillar tensor, BEV image, label image, label.
_FIXED_FRAME_BYTES = (
    C.NUM_PILLARS * (C.POINTS_PER_PILLAR * C.PILLAR_FEATURES + 3) * 4
    + 2 * (C.LABEL_IMAGE_ROWS * C.LABEL_IMAGE_COLS * 3)
    + C.GRID_ROWS * C.LABEL_COLS
)


def _check_free_space(where: Path, frames: int, sensor: SensorModel, pcd_format: str) -> None:
    """Refuse at once a tree that cannot fit: at least the fixed-size files and the uncompressed points per frame."""
    per_frame = _FIXED_FRAME_BYTES + (0 if pcd_format == "binary_compressed" else sensor.num_points * 18)
    folder = next(p for p in (where, *where.absolute().parents) if p.exists())
    free = shutil.disk_usage(folder).free
    if frames * per_frame > free:
        raise ValueError(
            f"{folder}: --frames {frames} needs at least {frames * per_frame / 1e9:.1f} GB ({per_frame / 1e6:.0f} MB "
            f"a frame), only {free / 1e9:.1f} GB free there"
        )


def _tree_files(root: Path) -> list[Path]:
    found = []
    for part in TREE_PARTS:
        path = root / part
        if path.is_file():
            found.append(path)
        elif path.is_dir():
            found += [Path(d) / n for d, _, names in os.walk(path) for n in names]
    return found


def _record_tree(manifest: kio.Manifest, root: Path, before: set[Path] | None = None) -> None:
    """Record the tree's files in its manifest; with ``before`` (an append) only those not in it, and the test
    descriptions (a file klane changed or that a user edited stays as the manifest had it)."""
    files = _tree_files(root)
    if before is not None:
        files = [p for p in files if p not in before or p.name == kio.TEST_DESCRIPTIONS]
    manifest.record(*files)


def generate(
    out_dir: str | os.PathLike,
    frames: int,
    seed: int,
    preset: str = "small",
    workers: int = 1,
    pcd_format: str = "ascii",
    camera: bool = True,
    sensor: str | SensorModel = "os2-64",
    overwrite: bool = False,
    progress: bool = False,
    test_split: str = "frames",
    frame_gap: tuple[float, str] | None = None,
    drive_frames: int | None = DEFAULT_DRIVE_FRAMES,
    test_fraction: float = 0.5,
    lean: bool = False,
    append: bool = False,
    road: str = "steady",
) -> Path:
    """Generate a synthetic K-Lane dataset in ``out_dir`` and return its path.

    ``test_split``, ``frame_gap``, ``drive_frames``, ``test_fraction``, ``road``: :func:`klane.sim.plan_dataset`'s. ``lean``:
    no camera, and no pillar tensors or BEV images on train frames (a training set: about a tenth of the disk). ``append``: add
    the drives to the complete klane tree at ``out_dir``, with sequence numbers and time strings after its own
    (its files stay as they are; description_frames_test.txt gets the new test frames' lines after its own).

    Byte-identical for the same arguments whatever ``workers`` is (klane-manifest.json aside: it holds times):
    every frame's randomness comes from ``SeedSequence([seed, sequence, 1, frame])`` and every sequence's world
    from ``SeedSequence([seed, sequence, 0, 0])``.

    The tree's manifest (klane-manifest.json) is written first as incomplete and finished after the last file,
    so an interrupted run is reported by ``klane check``. With ``overwrite`` a non-empty ``out_dir`` is replaced
    only when the new tree is complete: it is built beside it (``.<name>.klane-synth-new``) and swapped in; the
    old tree must hold only files klane wrote (else nothing happens and the first other file is named).

    Raises:
        FileExistsError: ``out_dir`` is not empty and ``overwrite`` is False.
        ValueError: bad frame count, preset, sensor or pcd format; ``overwrite`` would delete a file klane did
            not write.
        ValueError: the output folder is not writable (raised before any simulation).
    """
    if pcd_format not in ("ascii", "binary", "binary_compressed"):
        raise ValueError(f"--pcd-format {pcd_format!r}; choose from ascii, binary, binary_compressed")
    if workers < 1:
        raise ValueError(f"--workers {workers}: need at least 1")
    sensor_model = get_sensor(sensor)
    if lean:
        camera = False
    out = Path(out_dir)
    plan_args = {"test_split": test_split, "frame_gap": frame_gap, "drive_frames": drive_frames}
    plan_args.update(test_fraction=test_fraction, road=road)
    if append:
        if overwrite:
            raise ValueError("--append adds drives to OUT's tree; don't combine it with --overwrite")
        first, t_start, old = _append_start(out, sensor_model)
        plans = plan_dataset(frames, seed, preset, first_index=first, t_start_s=t_start, **plan_args)
        _check_free_space(out, sum(p.spec.frames for p in plans), sensor_model, pcd_format)
        return _generate_into(
            out, out, plans, seed, sensor_model, camera, pcd_format, workers, progress, lean=lean, old=old
        )
    plans = plan_dataset(frames, seed, preset, **plan_args)
    swap = _prepare_out_dir(out, overwrite)
    try:
        _check_free_space(swap.staging if swap else out, sum(p.spec.frames for p in plans), sensor_model, pcd_format)
    except BaseException:
        if swap is not None:
            swap.abort()
        raise
    if swap is None:
        out.mkdir(parents=True, exist_ok=True)
        return _generate_into(out, out, plans, seed, sensor_model, camera, pcd_format, workers, progress, lean=lean)
    with swap:  # an error while building removes the staging folder; OUT is untouched until the swap
        return _generate_into(
            swap.staging, out, plans, seed, sensor_model, camera, pcd_format, workers, progress, swap, lean=lean
        )


def _append_start(out: Path, sensor_model: SensorModel) -> tuple[int, float, list]:
    """(first new sequence number, where new time strings start, the tree's test descriptions) for ``--append``.

    Raises:
        ValueError: OUT is not a complete tree klane wrote (no manifest, an unfinished writer, a bad
            description_frames_test.txt), or its sequences were recorded with another sensor (a tree of clouds
            of two sizes trains and evaluates as neither).
    """
    manifest = kio.read_manifest(out) if out.is_dir() else None
    if manifest is None:
        raise ValueError(
            f"{out}: not a klane tree (no {kio.MANIFEST_NAME}); --append adds drives only to a tree klane wrote"
        )
    if not manifest.complete:
        raise ValueError(f"{out}: its tree is incomplete ({manifest.writer} did not finish); run klane check on it")
    index = kio.DatasetIndex(out)
    for name in index.sequences:
        seq_dir = kio.sequence_paths(out, name).description.parent
        points = read_sensor(seq_dir).points_per_frame
        if points != sensor_model.num_points:
            raise ValueError(
                f"{seq_dir}: recorded with {points:,}-point frames, not the {sensor_model.num_points:,} of "
                f"--sensor {sensor_model.name}; --append adds drives of the tree's own sensor"
            )
    numbers = [int(name[4:]) for name in index.sequences if name.startswith("seq_") and name[4:].isdigit()]
    last_ts = max((int(f.ts) for f in index.frames), default=0)
    descs_path = out / kio.TEST_DESCRIPTIONS
    old = list(kio.read_test_descriptions(descs_path).values()) if descs_path.exists() else []
    return max(numbers, default=0) + 1, last_ts / 1e9 + 1.0, old


def sensor_spec(sensor_model: SensorModel, camera: bool) -> SensorSpec | None:
    """What a sequence of another sensor than K-Lane's OS2-64 holds (its sensor.txt, as import-bag writes it, so
    klane check validates it); None for the OS2-64."""
    if sensor_model.num_points == POINTS_PER_FRAME:
        return None
    return SensorSpec(points_per_frame=sensor_model.num_points, camera_size=(IMAGE_W, IMAGE_H) if camera else None)


def write_sequence_files(root: Path, plan: SequencePlan, seed: int, spec: SensorSpec | None) -> Path:
    """A sequence's folders (all six data folders, even frontal_img without camera), its description.txt,
    calib_seq.txt, for another sensor sensor.txt, and the true ego poses; returns the sequence folder."""
    seq_dir = kio.make_sequence_dirs(root, plan.name)
    paths = kio.sequence_paths(root, plan.name)
    words = ["urban" if plan.spec.urban else "highway", "night" if plan.spec.night else "daylight"]
    kio.write_description(paths.description, words, overwrite=True)
    kio.write_calib(paths.calib, draw_calibration(calib_rng(seed, plan.spec.index)), overwrite=True, backup=False)
    if spec is not None:
        write_sensor(seq_dir, spec, overwrite=True)
    write_sim_poses(root, plan, _world(seed, plan))  # the ego-motion sidecar (klane.sim.egomotion)
    return seq_dir


def _generate_into(
    root, out, plans, seed, sensor_model, camera, pcd_format, workers, progress, swap=None, lean=False, old=None
) -> Path:
    """Write the whole tree into ``root`` (OUT or the staging folder of ``swap``), then swap it into ``out``.

    ``old``: the test descriptions of the tree the drives are appended to (its lines come first)."""
    before = set(_tree_files(root)) if old is not None else None
    manifest = kio.start_manifest(root, WRITER)
    spec = sensor_spec(sensor_model, camera)
    for plan in plans:
        write_sequence_files(root, plan, seed, spec)
    (root / "test").mkdir(parents=True, exist_ok=True)

    tasks = [
        _Task(str(root), plan, i, seed, sensor_model, camera, pcd_format, True, lean)
        for plan in plans
        for i in range(plan.spec.frames)
    ]
    results = list(run_tasks(_run_task, tasks, workers=workers, progress=progress, desc="klane synth"))

    descs = [kio.TestDescription(ts=ts, num_lanes=n, conditions=cond) for _, ts, test, n, cond in results if test]
    kio.write_test_descriptions(root / kio.TEST_DESCRIPTIONS, [*(old or ()), *descs], overwrite=True)
    _record_tree(manifest, root, before)
    manifest.finish()  # last: the tree at root is complete
    if swap is not None:
        foreign = _foreign_files(out)  # checked before the work, and again now: the old parts are deleted
        if foreign:
            raise ValueError(f"{foreign[0]}: appeared in the tree while klane synth ran; nothing was replaced")
        swap.finish()
    log.info("wrote %d frames (%d test) in %d sequences to %s", len(results), len(descs), len(plans), out)
    return out
