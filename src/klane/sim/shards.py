"""``klane synth OUT --frames N --shard I/K``: shard I of K of the tree ``klane synth OUT --frames N`` writes, so K
hosts or array-job tasks synthesise one tree into a shared OUT. Sequences are independent (every sequence's world
and every frame's randomness come from the seed alone, klane.sim.generate), so shard I writes the sequences I,
I+K, ... with exactly the bytes one process writes, each file atomically. A shard records what it wrote in
``OUT/.klane-synth-shards/I-of-K.json`` once all its frames are written; the shard that finds all K records (the
last to end) writes ``description_frames_test.txt`` and the manifest, under a lock on OUT, and removes the records.
A killed shard is rerun alone: it removes its own sequences' temp files and writes its frames again (the same
bytes); the others are untouched. The tree equals a one-process ``klane synth`` byte for byte, the manifest aside
(it holds times), and ``klane check`` passes on it."""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path

from klane import io as kio
from klane.atomic import atomic_write_text, remove_stale_temps
from klane.errors import InputError
from klane.outputs import FolderLock, probe_writable
from klane.sim.generate import (
    WRITER,
    _check_free_space,
    _record_tree,
    _run_task,
    _Task,
    sensor_spec,
    write_sequence_files,
)
from klane.sim.presets import plan_dataset
from klane.sim.sensor import get_sensor
from klane.workers import run_tasks, shard_items

log = logging.getLogger(__name__)

RECORDS = ".klane-synth-shards"


def generate_shard(
    out_dir: str | os.PathLike,
    frames: int,
    seed: int,
    shard: tuple[int, int],
    preset: str = "small",
    workers: int = 1,
    pcd_format: str = "ascii",
    camera: bool = True,
    sensor: str = "os2-64",
    progress: bool = False,
) -> bool:
    """Write shard ``shard`` = (I, K) of the tree of these arguments into ``out_dir``; True when this call also
    finished the tree (all K shards written).

    Raises:
        FileExistsError: OUT is a file or holds a finished tree.
        ValueError: bad arguments; another shard's record of other arguments (named).
    """
    if pcd_format not in ("ascii", "binary", "binary_compressed"):
        raise ValueError(f"--pcd-format {pcd_format!r}; choose from ascii, binary, binary_compressed")
    if workers < 1:
        raise ValueError(f"--workers {workers}: need at least 1")
    sensor_model = get_sensor(sensor)
    plans = plan_dataset(frames, seed, preset)
    mine = shard_items(plans, shard)
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise FileExistsError(f"{out}: exists and is not a directory")
    manifest = kio.read_manifest(out) if out.is_dir() else None
    if (manifest is not None and manifest.complete) or (out / "description_frames_test.txt").exists():
        raise FileExistsError(f"{out}: holds a finished tree; --shard writes a tree's shards into a new folder")
    params = {
        "frames": frames,
        "seed": seed,
        "preset": preset,
        "pcd_format": pcd_format,
        "camera": camera,
        "sensor": sensor_model.name,
        "shards": shard[1],
    }
    _check_records(out, params)
    probe_writable(out, "OUT")
    _check_free_space(out, sum(p.spec.frames for p in mine), sensor_model, pcd_format)
    spec = sensor_spec(sensor_model, camera)
    for plan in mine:
        seq_dir = write_sequence_files(out, plan, seed, spec)
        for folder in (seq_dir, *(p for p in seq_dir.iterdir() if p.is_dir())):
            remove_stale_temps(folder, [""])  # a killed run of this shard: only this shard writes here
    (out / "test").mkdir(parents=True, exist_ok=True)
    tasks = [
        _Task(str(out), plan, i, seed, sensor_model, camera, pcd_format, True)
        for plan in mine
        for i in range(plan.spec.frames)
    ]
    results = list(
        run_tasks(_run_task, tasks, workers=workers, progress=progress, desc=f"klane synth {shard[0]}/{shard[1]}")
    )
    # test labels share test/ with other shards: only the temps of this shard's own label files go
    remove_stale_temps(out / "test", [f"bev_tensor_label_{ts}.pickle" for _, ts, test, _, _ in results if test])
    record = {
        **params,
        "shard": shard[0],
        "sequences": [p.name for p in mine],
        "frames_written": [[seq, ts, test, n, list(cond)] for seq, ts, test, n, cond in results],
    }
    (out / RECORDS).mkdir(exist_ok=True)
    atomic_write_text(_record_path(out, shard[0], shard[1]), json.dumps(record) + "\n", overwrite=True)
    return _finish_if_complete(out, params, plans)


def _record_path(out: Path, i: int, k: int) -> Path:
    return out / RECORDS / f"{i}-of-{k}.json"


def _check_records(out: Path, params: dict) -> None:
    """Refuse to add a shard to records of other arguments (another --frames, --seed, K, ...)."""
    folder = out / RECORDS
    if not folder.is_dir():
        return
    for path in sorted(folder.glob("*.json")):
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            continue  # unreadable: rewritten by its own shard's rerun
        if not isinstance(data, dict):
            continue
        for key, value in params.items():
            if data.get(key) != value:
                raise InputError(
                    f"{path}: a shard of another tree ({key}={data.get(key)!r} there, {value!r} here); "
                    "give the same arguments to every shard, or another OUT"
                )


def _frames_written(out: Path, k: int) -> dict[str, list[tuple]]:
    """The frames the ``k`` shard records list, by sequence: (ts, test, lane count, conditions), records in order."""
    written = {}
    for i in range(k):
        data = json.loads(_record_path(out, i, k).read_text(encoding="utf-8"))
        for seq, ts, test, n, cond in data["frames_written"]:
            written.setdefault(seq, []).append((ts, test, n, tuple(cond)))
    return written


def _test_descriptions(out: Path, params: dict, plans, written: dict[str, list[tuple]]) -> list:
    """The test frames' descriptions in the one-process order (sequences, then frames), each plan's frames checked
    to be all listed and all on disk (InputError naming the first missing)."""
    descs = []
    for plan in plans:  # the one-process order: sequences, then frames
        frames = written.get(plan.name, [])
        if len(frames) != plan.spec.frames:
            raise InputError(
                f"{out}: shard records list {len(frames)} frames of {plan.name}, expected "
                f"{plan.spec.frames}; rerun the shard that writes it"
            )
        for ts, test, n, cond in frames:
            paths = kio.frame_paths(out, plan.name, ts, "test" if test else "train")
            kinds = ["pc", "label", "bev_tensor", "bev_image", "bev_image_label"]
            if params["camera"]:
                kinds.append("frontal_img")
            gone = [paths[kind] for kind in kinds if not paths[kind].is_file()]
            if gone:
                raise InputError(f"{gone[0]}: missing, though its shard's record lists it; rerun that shard")
            if test:
                descs.append(kio.TestDescription(ts=ts, num_lanes=n, conditions=cond))
    return descs


def _finish_if_complete(out: Path, params: dict, plans) -> bool:
    """The last shard: every record present -> the test descriptions and the manifest, under OUT's lock."""
    k = params["shards"]
    if not all(_record_path(out, i, k).is_file() for i in range(k)):
        return False
    try:
        lock = FolderLock(out, "klane synth shard")
    except InputError:
        return False  # another shard is finishing it
    try:
        manifest = kio.read_manifest(out)
        if manifest is not None and manifest.complete:
            return False
        descs = _test_descriptions(out, params, plans, _frames_written(out, k))
        manifest = kio.start_manifest(out, WRITER)
        kio.write_test_descriptions(out / "description_frames_test.txt", descs, overwrite=True)
        _record_tree(manifest, out)
        manifest.finish()
        for i in range(k):
            _record_path(out, i, k).unlink()
        (out / RECORDS).rmdir()
        log.info("finished the tree of %d shards in %s", k, out)
        return True
    finally:
        lock.close()
