"""klane synth's drives: --test-split drives, --frame-gap, more drives as frames grow, --append, --lean."""

from __future__ import annotations

import os

import numpy as np
import pytest

from klane.sim import build_world, plan_dataset, world_rng
from klane.sim.presets import KLANE_SEQUENCES, parse_frame_gap
from klane.sim.world import ego_pose


def _mix(plans) -> dict[tuple[bool, bool], int]:
    out: dict[tuple[bool, bool], int] = {}
    for p in plans:
        key = (p.spec.urban, p.spec.night)
        out[key] = out.get(key, 0) + p.spec.frames
    return out


def test_frames_split_interleaves_every_drive():
    plans = plan_dataset(200, 0, "klane", test_split="frames")
    assert all(any(p.test) and not all(p.test) for p in plans)


def test_drives_split_holds_out_whole_drives():
    plans = plan_dataset(300, 4, "klane", test_split="drives", drive_frames=10)
    held = [p for p in plans if p.test[0]]
    assert all(len(set(p.test)) == 1 for p in plans)  # a drive is all test or all train
    assert held and len(held) < len(plans)
    n_test = sum(p.spec.frames for p in held)
    assert 0.3 * 300 <= n_test <= 0.5 * 300
    few = plan_dataset(300, 4, "klane", test_split="drives", drive_frames=10, test_fraction=0.1)
    assert 0 < sum(p.spec.frames for p in few if p.test[0]) <= 30


def test_drives_split_needs_two_drives():
    with pytest.raises(ValueError, match="--test-split drives needs at least 2 drives"):
        plan_dataset(3, 0, "small", test_split="drives")


def test_more_drives_as_frames_grow_keep_the_mix():
    small = plan_dataset(200, 0, "klane")
    assert len(small) == len(KLANE_SEQUENCES)  # the 15 groups as before
    big = plan_dataset(3000, 0, "klane")
    assert len(big) > 2 * len(KLANE_SEQUENCES)
    assert max(p.spec.frames for p in big) <= 100
    assert sum(p.spec.frames for p in big) == 3000
    assert [p.spec.index for p in big] == list(range(1, len(big) + 1))
    # the urban/highway x day/night shares of the 15 weighted groups hold at any size
    weights = {}
    for urban, night, w, _ in KLANE_SEQUENCES:
        weights[(urban, night)] = weights.get((urban, night), 0.0) + w
    total = sum(weights.values())
    for key, frames in _mix(big).items():
        assert abs(frames / 3000 - weights[key] / total) < 0.01
    assert sum(p.spec.traffic == "congested" for p in big) > 1  # the congested group is driven several times
    one = plan_dataset(60, 0, "small", drive_frames=1)
    assert len(one) == 60 and all(p.spec.frames == 1 for p in one)


def test_frame_gap_in_seconds_and_metres():
    plans = plan_dataset(40, 1, "small", frame_gap=(2.0, "s"))
    t = np.array([int(ts) for ts in plans[0].ts]) / 1e9
    assert np.allclose(np.diff(t), 2.0, atol=0.01)
    plans = plan_dataset(40, 1, "small", frame_gap=(15.0, "m"))
    for plan in plans[:2]:
        world = build_world(world_rng(1, plan.spec.index), plan.spec)
        s = [ego_pose(world, i)[0] for i in range(plan.spec.frames)]
        assert np.allclose(np.diff(s), 15.0, atol=1e-6)
        assert world.road.length_m > s[-1] + 46.0  # the road is built for the whole spread-out drive
    default = plan_dataset(40, 1, "small")
    assert default[0].spec.frame_dt_s == pytest.approx(0.1)


@pytest.mark.parametrize("text", ["0", "-1s", "fast", "1000m", "61"])
def test_bad_frame_gap(text):
    with pytest.raises(ValueError, match="--frame-gap"):
        parse_frame_gap(text)


def test_frame_gap_parses():
    assert parse_frame_gap("2s") == (2.0, "s")
    assert parse_frame_gap("0.5") == (0.5, "s")
    assert parse_frame_gap("15m") == (15.0, "m")


def test_cli_bad_frame_gap_one_line(tmp_path, capsys):
    from klane.cli import main

    assert main(["synth", str(tmp_path / "o"), "--frame-gap", "soon"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--frame-gap 'soon'" in err[0]
    assert not (tmp_path / "o").exists()


def test_append_refuses_a_tree_klane_did_not_write(tmp_path, capsys):
    from klane.cli import main

    tree = tmp_path / "real"
    (tree / "train" / "seq_1" / "pc").mkdir(parents=True)
    (tree / "train" / "seq_1" / "pc" / "pc_000100000000000.pcd").write_text("x")
    assert main(["synth", str(tree), "--frames", "1", "--append"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not a klane tree" in err[0]
    assert sorted(p.name for p in tree.rglob("*")) == ["pc", "pc_000100000000000.pcd", "seq_1", "train"]


def _snapshot(root) -> dict[str, tuple[bytes, int]]:
    return {
        str(p.relative_to(root)): (p.read_bytes(), p.stat().st_mtime_ns)
        for p in root.rglob("*")
        if p.is_file() and p.name != "klane-manifest.json"
    }


@pytest.mark.slow  # 5 lean frames and two klane checks (~3 s)
def test_append_and_lean(tmp_path):
    from klane.cli import main
    from klane.io import TEST_DESCRIPTIONS, DatasetIndex
    from klane.io.check import check_tree

    tree = tmp_path / "t"
    args = ["--preset", "small", "--lean", "--pcd-format", "binary_compressed"]
    assert main(["synth", str(tree), "--frames", "3", "--seed", "1", *args]) == 0
    report = check_tree(tree)
    assert report.ok
    n_train = report.splits["train"]
    assert report.missing["bev_tensor"] == n_train and report.missing["frontal_img"] == 3  # missing, not broken
    assert not list(tree.rglob("frontal_img_*"))
    for rec in DatasetIndex(tree).frames:  # train frames lean; test frames keep the pillars the published loader needs
        assert rec.has("bev_tensor") == rec.has("bev_image") == (rec.split == "test"), rec.ts
    before = _snapshot(tree)
    old_descs = (tree / TEST_DESCRIPTIONS).read_bytes()

    assert main(["synth", str(tree), "--frames", "2", "--seed", "2", "--append", "--drive-frames", "1", *args]) == 0
    after = _snapshot(tree)
    for rel, value in before.items():
        if rel != TEST_DESCRIPTIONS:
            assert after[rel] == value, rel  # nothing of the old tree rewritten
    new_descs = (tree / TEST_DESCRIPTIONS).read_bytes()
    assert new_descs.startswith(old_descs) and len(new_descs) > len(old_descs)
    index = DatasetIndex(tree)
    assert sorted(index.sequences) == ["seq_1", "seq_2", "seq_3"]
    assert len(index.frames) == 5 and len({f.ts for f in index.frames}) == 5
    old_ts = max(int(f.ts) for f in index.frames if f.seq == "seq_1")
    assert all(int(f.ts) > old_ts for f in index.frames if f.seq != "seq_1")
    report = check_tree(tree)
    assert report.ok, report.render()
    # the manifest lists the new files, so --overwrite may still replace the whole tree
    from klane.io import read_manifest

    manifest = read_manifest(tree)
    assert manifest.complete and manifest.not_written_by_klane("train") == []
    assert os.path.exists(tree / "train" / "seq_3" / "description.txt")


def _seen(world, metres: float = 300.0) -> np.ndarray:
    r = world.road
    return (r.s > world.ego_s0) & (r.s < world.ego_s0 + metres)


def _road_changes(plan, seed: int) -> dict[str, bool]:
    from klane.sim.road import NONE

    world = build_world(world_rng(seed, plan.spec.index), plan.spec)
    road, seen = world.road, _seen(world)
    widths = np.diff([line.offset[seen] for line in road.lines], axis=0)
    regular = [w for w, extra in zip(widths, road.lane_extra) if not extra]
    opened = [np.count_nonzero(np.diff((w > 0.25).astype(int)) != 0) for w, e in zip(widths, road.lane_extra) if e]
    no_paint = np.logical_and.reduce([line.kind[seen] == NONE for line in road.lines])
    return {
        "widths": max(np.ptp(w) for w in regular) > 0.05,
        "lane_count": max(opened, default=0) >= 2,  # a lane that opens and closes again along the drive
        "junction": bool(no_paint.any()),
    }


@pytest.mark.slow  # 40 worlds built (~1 s)
def test_changing_road_changes_along_the_drive():
    seed = 3
    plans = plan_dataset(90, seed, "klane", road="changing", frame_gap=(40.0, "m"), drive_frames=6)
    found = [_road_changes(p, seed) for p in plans]
    assert any(f["widths"] for f in found)
    assert any(f["lane_count"] for f in found)
    assert any(f["junction"] for f, p in zip(found, plans) if p.spec.urban)
    steady = [_road_changes(p, seed) for p in plan_dataset(90, seed, "klane", frame_gap=(40.0, "m"), drive_frames=6)]
    assert not any(f["widths"] or f["junction"] for f in steady)  # the check can tell a steady road


@pytest.mark.slow  # two simulated frames of a changing road (~2 s)
def test_changing_road_frames_have_valid_labels():
    from klane.geometry.labels import rasterize_polylines
    from klane.labels import validate_label
    from klane.sim import SENSORS, simulate_frame

    plans = plan_dataset(8, 5, "small", road="changing", frame_gap=(40.0, "m"))
    for plan in plans[:2]:
        world = build_world(world_rng(5, plan.spec.index), plan.spec)
        res = simulate_frame(world, plan, plan.spec.frames - 1, 5, SENSORS["os2-64"], camera=False)
        assert {2, 3} <= set(res.truth.polylines)  # the ego lane's lines
        assert validate_label(rasterize_polylines(res.truth.polylines)) == []


@pytest.mark.slow  # one frame synthesised (~2 s)
def test_append_refuses_another_sensor(tmp_path, capsys):
    from klane.cli import main

    tree = tmp_path / "t"
    args = ["--preset", "small", "--lean", "--pcd-format", "binary_compressed", "--frames", "1"]
    assert main(["synth", str(tree), *args, "--sensor", "vlp-32"]) == 0
    before = _snapshot(tree)
    capsys.readouterr()
    assert main(["synth", str(tree), *args, "--seed", "2", "--append"]) == 2  # the default sensor: os2-64
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "seq_1: recorded with" in err[-1] and "--sensor os2-64" in err[-1], err
    assert _snapshot(tree) == before
