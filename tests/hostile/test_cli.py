"""Hostile command lines: existing outputs, read-only and full output folders, folders given for files, bad sizes
and options, bad config files, a bad label met inside a DataLoader worker, a read-only dataset. Each asserts exit
2, one line naming the file or option, no traceback, and every pre-existing file byte-identical afterwards.

Read-only and full folders are real tmpfs mounts (root ignores file modes); the tests skip where mounting is not
permitted.
"""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from klane.cli import main

# ---- helpers ----------------------------------------------------------------------------------------------------


def _refused(capsys, argv: list[str], *names: str) -> str:
    """Run ``klane argv``: exit 2, one error line naming each of ``names``, no traceback. Returns the line."""
    rc = main(argv)
    captured = capsys.readouterr()
    assert "Traceback" not in captured.err
    errors = [line for line in captured.err.splitlines() if line.startswith(f"klane {argv[0]}: ")]
    assert rc == 2, captured.err
    assert len(errors) == 1, captured.err
    for name in names:
        assert str(name) in errors[0], errors[0]
    return errors[0]


# The big pillar and BEV image pickles: a projection network trains on the clouds, labels and descriptions alone.
_BIG = shutil.ignore_patterns("bev_tensor_[0-9]*", "bev_image_*")


def _mount(target: Path, options: str) -> None:
    target.mkdir(parents=True, exist_ok=True)
    argv = ["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(target)]
    r = subprocess.run(argv, check=False, capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({r.stderr.strip() or r.returncode})")


def _umount(target: Path) -> None:
    """Unmount a test's tmpfs; lazily when a file on it is still open (it goes with its last descriptor), so a test
    never leaves a mount behind."""
    if subprocess.run(["umount", str(target)], check=False, capture_output=True).returncode != 0:
        subprocess.run(["umount", "-l", str(target)], check=False, capture_output=True)


@pytest.fixture
def readonly_dir(tmp_path):
    d = tmp_path / "ro"
    _mount(d, "ro,size=64k")
    yield d
    _umount(d)


@pytest.fixture
def full_dir(tmp_path):
    d = tmp_path / "full"
    _mount(d, "size=64k")
    try:
        with open(d / "filler", "wb") as f:
            while True:
                f.write(b"\0" * 4096)
                f.flush()
    except OSError:
        pass
    yield d
    _umount(d)


@pytest.fixture(scope="module")
def preds(sim_tree, tmp_path_factory):
    out = tmp_path_factory.mktemp("preds") / "pred"
    assert main(["heuristic", "--data-root", str(sim_tree), "--out", str(out)]) == 0
    return out


# ---- item 3: every output refuses an existing target unless --overwrite -----------------------------------------


@pytest.mark.slow  # ~2.0 s
def test_evaluate_json_refuses_an_existing_file(snapshot, sim_tree, preds, tmp_path, capsys):
    target = tmp_path / "scores.json"
    target.write_text("mine\n")
    before = snapshot(sim_tree, preds, tmp_path)
    _refused(
        capsys,
        ["evaluate", "--data-root", str(sim_tree), "--pred-dir", str(preds), "--json", str(target)],
        target,
        "--overwrite",
    )
    assert snapshot(sim_tree, preds, tmp_path) == before
    assert (
        main(["evaluate", "--data-root", str(sim_tree), "--pred-dir", str(preds), "--json", str(target), "--overwrite"])
        == 0
    )
    assert json.loads(target.read_text())["frames"] == 3


def test_check_json_refuses_an_existing_file(snapshot, sim_tree, tmp_path, capsys):
    target = tmp_path / "report.json"
    target.write_text("mine\n")
    before = snapshot(sim_tree, tmp_path)
    _refused(capsys, ["check", str(sim_tree), "--quick", "--no-progress", "--json", str(target)], target)
    assert snapshot(sim_tree, tmp_path) == before


def test_stats_out_refuses_existing_files_before_printing(snapshot, sim_tree, tmp_path, capsys):
    out = tmp_path / "st"
    out.mkdir()
    (out / "stats.md").write_text("my notes\n")
    before = snapshot(sim_tree, tmp_path)
    rc = main(["stats", str(sim_tree), "--out", str(out)])
    captured = capsys.readouterr()
    assert rc == 2 and "Traceback" not in captured.err
    assert str(out / "stats.md") in captured.err and captured.out == ""  # refused before the work
    assert snapshot(sim_tree, tmp_path) == before


@pytest.mark.slow  # ~0.9 s
def test_stats_json_stdout_is_only_the_json(sim_tree, tmp_path, capsys):
    assert main(["stats", str(sim_tree), "--json", "--out", str(tmp_path / "st")]) == 0
    captured = capsys.readouterr()
    assert json.loads(captured.out)["num_frames"] == 6  # nothing after the JSON on stdout
    assert "wrote stats.json" in captured.err


def test_infer_out_refuses_an_existing_file_before_loading(snapshot, sim_tree, tmp_path, capsys):
    target = tmp_path / "lanes.json"
    target.write_text("mine\n")
    pcd = min((sim_tree / "train").rglob("*.pcd"))
    before = snapshot(sim_tree, tmp_path)
    _refused(capsys, ["infer", "--ckpt", str(tmp_path / "none.pt"), str(pcd), "--out", str(target)], target)
    assert snapshot(sim_tree, tmp_path) == before


def test_eval_out_refuses_and_overwrite_leaves_no_stale_predictions(snapshot, sim_tree, tmp_path, capsys):
    out = tmp_path / "ev"
    args = ["eval", "--model", "heuristic", "--data-root", str(sim_tree), "--out", str(out)]
    assert main(args) == 0
    assert len(list((out / "predictions").glob("*.npz"))) == 3
    before = snapshot(sim_tree, tmp_path)
    _refused(capsys, args, out / "metrics.json", "--overwrite")
    assert snapshot(sim_tree, tmp_path) == before
    assert main([*args, "--overwrite", "--max-frames", "1"]) == 0
    assert len(list((out / "predictions").glob("*.npz"))) == 1  # the two old ones did not stay beside it
    assert json.loads((out / "metrics.json").read_text())["frames"] == 1
    assert sorted(p.name for p in out.iterdir()) == ["metrics.json", "predictions", "table.md"]


def test_eval_overwrite_never_deletes_a_file_klane_did_not_write(snapshot, sim_tree, tmp_path, capsys):
    out = tmp_path / "ev"
    args = ["eval", "--model", "heuristic", "--data-root", str(sim_tree), "--out", str(out)]
    assert main(args) == 0
    notes = out / "predictions" / "notes.txt"
    notes.write_text("mine\n")
    before = snapshot(sim_tree, tmp_path)
    _refused(capsys, [*args, "--overwrite"], notes)
    assert snapshot(sim_tree, tmp_path) == before


def test_train_out_refuses_a_folder_holding_a_run(snapshot, sim_tree, tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text("{}\n")  # a run killed before its first checkpoint
    (run / "metrics.jsonl").write_text('{"step": 1}\n')
    before = snapshot(sim_tree, tmp_path)
    _refused(
        capsys,
        [
            "train",
            "--config",
            "demo",
            "--data-root",
            str(sim_tree),
            "--out",
            str(run),
            "--epochs",
            "1",
            "--no-progress",
        ],
        run / "config.json",
        "--overwrite",
    )
    assert snapshot(sim_tree, tmp_path) == before


def test_demo_out_refuses_a_finished_demo_and_foreign_folders(snapshot, tmp_path, capsys):
    out = tmp_path / "demo"
    out.mkdir()
    (out / "demo.json").write_text("{}\n")
    before = snapshot(tmp_path)
    _refused(capsys, ["demo", "--out", str(out), "--frames", "4", "--epochs", "1"], out / "demo.json", "--overwrite")
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "thesis.tex").write_text("mine\n")
    before = snapshot(tmp_path)
    _refused(capsys, ["demo", "--out", str(mine), "--frames", "4", "--epochs", "1"], mine / "thesis.tex")
    assert snapshot(tmp_path) == before


# ---- item 6: one-line errors, checked before the work ----------------------------------------------------------


@pytest.mark.parametrize("command", ["evaluate", "check"])
def test_json_pointing_at_a_folder(sim_tree, preds, tmp_path, capsys, command):
    folder = tmp_path / "a-folder"
    folder.mkdir()
    argv = {
        "evaluate": ["evaluate", "--data-root", str(sim_tree), "--pred-dir", str(preds), "--json", str(folder)],
        "check": ["check", str(sim_tree), "--quick", "--no-progress", "--json", str(folder)],
    }[command]
    line = _refused(capsys, argv, folder, "--json")
    assert "folder" in line
    assert list(folder.iterdir()) == []


@pytest.mark.slow  # ~1 s: runs every writing command
def test_read_only_output_folders_fail_before_the_work(snapshot, sim_tree, preds, readonly_dir, tmp_path, capsys):
    ckpt = tmp_path / "not-read.pt"  # every target is checked before the checkpoint is loaded
    ckpt.write_bytes(b"never read\n")
    pcd = min((sim_tree / "train").rglob("*.pcd"))
    before = snapshot(sim_tree, preds, tmp_path)
    cases = [
        ["evaluate", "--data-root", str(sim_tree), "--pred-dir", str(preds), "--json", str(readonly_dir / "s.json")],
        ["stats", str(sim_tree), "--out", str(readonly_dir / "st")],
        ["eval", "--model", "heuristic", "--data-root", str(sim_tree), "--out", str(readonly_dir / "ev")],
        ["heuristic", "--data-root", str(sim_tree), "--out", str(readonly_dir / "pred")],
        ["check", str(sim_tree), "--quick", "--no-progress", "--json", str(readonly_dir / "c.json")],
        [
            "train",
            "--config",
            "demo",
            "--data-root",
            str(sim_tree),
            "--out",
            str(readonly_dir / "run"),
            "--no-progress",
        ],
        ["demo", "--out", str(readonly_dir / "demo"), "--frames", "4"],
        ["infer", "--ckpt", str(ckpt), str(pcd), "--out", str(readonly_dir / "lanes.json")],
        ["export", "--ckpt", str(ckpt), "--onnx", str(readonly_dir / "m.onnx")],
        ["convert-official", str(ckpt), str(readonly_dir / "converted.pt")],
        [
            "explain",
            "--ckpt",
            str(ckpt),
            "--data-root",
            str(sim_tree),
            "--frame",
            "000000000000001",
            "--out",
            str(readonly_dir / "ex"),
        ],
        ["export-bag", str(sim_tree), str(readonly_dir / "drive.bag")],
        ["import-bag", str(ckpt), str(readonly_dir / "imported"), "--conditions", "urban,daylight"],
    ]
    for argv in cases:
        rc = main(argv)
        captured = capsys.readouterr()
        assert rc == 2 and "Traceback" not in captured.err, (argv, captured.err)
        line = [x for x in captured.err.splitlines() if x.startswith(f"klane {argv[0]}: ")]
        assert len(line) == 1 and str(readonly_dir) in line[0] and "Read-only" in line[0], (argv, captured.err)
        if argv[0] in ("stats", "evaluate"):
            assert "|" not in captured.out  # no table printed: refused before the work
    assert snapshot(sim_tree, preds, tmp_path) == before
    assert list(readonly_dir.iterdir()) == []


def test_full_output_folder_fails_before_the_work(snapshot, sim_tree, full_dir, capsys):
    before = snapshot(sim_tree, full_dir)
    line = _refused(
        capsys, ["eval", "--model", "heuristic", "--data-root", str(sim_tree), "--out", str(full_dir / "ev")], full_dir
    )
    assert "No space left" in line
    _refused(capsys, ["stats", str(sim_tree), "--out", str(full_dir / "st")], full_dir)
    assert snapshot(sim_tree, full_dir) == before


@pytest.mark.parametrize(
    "setting",
    ["train.batch_size=0", "train.log_every=0", "data.workers=-1", "data.max_train_frames=0", "train.lr=-1.0"],
)
def test_train_refuses_non_positive_sizes(sim_tree, tmp_path, capsys, setting):
    run = tmp_path / "run"
    _refused(
        capsys,
        [
            "train",
            "--config",
            "demo",
            "--data-root",
            str(sim_tree),
            "--out",
            str(run),
            "--no-progress",
            "--set",
            setting,
        ],
        setting.split("=")[0],
    )
    assert not run.exists()


def test_export_refuses_an_opset_torch_cannot_write(tmp_path, capsys):
    pytest.importorskip("torch")
    ckpt = tmp_path / "none.pt"  # the opset is checked before the checkpoint is read
    _refused(capsys, ["export", "--ckpt", str(ckpt), "--onnx", str(tmp_path / "m.onnx"), "--opset", "3"], "--opset 3")
    assert not (tmp_path / "m.onnx").exists()


def test_device_cuda_without_cuda(sim_tree, tmp_path, capsys):
    torch = pytest.importorskip("torch")
    if torch.cuda.is_available():
        pytest.skip("CUDA is available here")
    run = tmp_path / "run"
    _refused(
        capsys,
        [
            "train",
            "--config",
            "demo",
            "--data-root",
            str(sim_tree),
            "--out",
            str(run),
            "--no-progress",
            "--set",
            "train.device='cuda'",
        ],
        "train.device",
    )
    assert not run.exists()


@pytest.mark.slow  # ~1.4 s
def test_bad_label_inside_a_dataloader_worker_names_the_file(snapshot, sim_tree, tmp_path, capsys):
    bad = tmp_path / "bad"
    shutil.copytree(sim_tree, bad, ignore=_BIG)
    label = min((bad / "train").rglob("bev_tensor_label_*.pickle"))
    label.write_bytes(b"not a pickle\n")
    before = snapshot(bad)
    _refused(
        capsys,
        [
            "train",
            "--config",
            "demo",
            "--data-root",
            str(bad),
            "--out",
            str(tmp_path / "run"),
            "--epochs",
            "1",
            "--no-progress",
            "--cache-dir",
            "none",
            "--set",
            "data.workers=1",
            "train.val_every=0",
        ],
        label,
    )
    assert snapshot(bad) == before


# ---- item 9: options and values named ---------------------------------------------------------------------------


@pytest.mark.slow  # ~5.1 s
def test_eval_max_frames_negative(sim_tree, tmp_path, capsys):
    _refused(
        capsys,
        [
            "eval",
            "--model",
            "heuristic",
            "--data-root",
            str(sim_tree),
            "--out",
            str(tmp_path / "ev"),
            "--max-frames",
            "-2",
        ],
        "--max-frames -2",
    )
    assert not (tmp_path / "ev").exists()


@pytest.mark.parametrize(
    "argv, option",
    [
        (["train", "--config", "demo", "--epochs", "-1"], "--epochs -1"),
        (["train", "--config", "demo", "--set", "train.seed=-1"], "train.seed"),
        (["demo", "--epochs", "-1"], "--epochs -1"),
        (["demo", "--seed", "-1"], "--seed -1"),
    ],
)
def test_negative_counts_name_the_option(sim_tree, tmp_path, capsys, argv, option):
    extra = ["--data-root", str(sim_tree)] if argv[0] == "train" else []
    _refused(capsys, [*argv, *extra, "--out", str(tmp_path / "out")], option)
    assert not (tmp_path / "out").exists()


def test_synth_negative_seed_names_the_option(tmp_path, capsys):
    _refused(capsys, ["synth", str(tmp_path / "sim"), "--frames", "2", "--seed", "-1"], "--seed -1")
    assert not (tmp_path / "sim").exists()


@pytest.mark.parametrize(
    "text, expected",
    [
        ("def config():\n    return {}['model']\n", "line 2: KeyError"),
        ("def config(:\n", "line 1"),
    ],
)
def test_a_broken_config_file_is_named_with_its_line(tmp_path, capsys, text, expected):
    path = tmp_path / "mine.py"
    path.write_text(text)
    _refused(capsys, ["train", "--config", str(path), "--out", str(tmp_path / "run")], path.name, expected)


def test_a_json_config_is_refused_by_name(tmp_path, capsys):
    path = tmp_path / "mine.json"
    path.write_text("{}\n")
    _refused(capsys, ["train", "--config", str(path), "--out", str(tmp_path / "run")], path.name, ".py")


def test_missing_pcd_fields_name_the_file(tmp_path, capsys):
    pytest.importorskip("torch")
    from klane.data import load_inputs
    from klane.io import FrameRecord, write_pcd

    path = tmp_path / "xy.pcd"
    points = np.zeros(3, dtype=[("x", np.float32), ("y", np.float32)])
    write_pcd(path, points)
    record = FrameRecord(seq="", ts="000000000000001", split="unlabelled", paths={"pc": path})
    with pytest.raises(ValueError, match=f"{path}.*z"):
        load_inputs(record, "proj")


# ---- item 7: training's cache lives outside the data root ------------------------------------------------------


def test_training_cache_defaults_to_the_user_cache(sim_tree, tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    from klane.data.dataset import default_cache_dir, resolve_cache_dir

    folder = resolve_cache_dir(str(sim_tree), "")
    assert folder == str(default_cache_dir(sim_tree))
    assert Path(folder).is_relative_to(tmp_path / "xdg" / "klane")
    other = tmp_path / "other" / sim_tree.name
    assert default_cache_dir(other) != default_cache_dir(sim_tree)  # keyed by the root's path, not only its name
    assert resolve_cache_dir(str(sim_tree), "none") is None


@pytest.mark.slow  # ~1.9 s
def test_read_only_dataset_trains(snapshot, sim_tree, tmp_path, monkeypatch, capsys):
    pytest.importorskip("torch")
    ro = tmp_path / "ro-tree"
    _mount(ro, "size=64m")
    try:
        shutil.copytree(sim_tree, ro, dirs_exist_ok=True, ignore=_BIG)
        if subprocess.run(["mount", "-o", "remount,ro", str(ro)], check=False, capture_output=True).returncode != 0:
            pytest.skip("cannot remount read-only")
        before = snapshot(ro)
        monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
        run = tmp_path / "run"
        rc = main(
            [
                "train",
                "--config",
                "demo",
                "--data-root",
                str(ro),
                "--out",
                str(run),
                "--epochs",
                "1",
                "--no-progress",
                "--set",
                "data.max_train_frames=1",
                "train.val_every=0",
                "data.workers=0",
            ]
        )
        assert rc == 0, capsys.readouterr().err
        assert (run / "last.pt").is_file()
        assert list((tmp_path / "xdg" / "klane" / "inputs").rglob("*.proj.v*.bin"))  # the cache went there
        assert snapshot(ro) == before
        custom = tmp_path / "mycache"
        assert (
            main(
                [
                    "train",
                    "--config",
                    "demo",
                    "--data-root",
                    str(ro),
                    "--out",
                    str(tmp_path / "run2"),
                    "--epochs",
                    "1",
                    "--no-progress",
                    "--cache-dir",
                    str(custom),
                    "--set",
                    "data.max_train_frames=1",
                    "train.val_every=0",
                    "data.workers=0",
                ]
            )
            == 0
        )
        assert list(custom.glob("*.proj.v*.bin"))
    finally:
        _umount(ro)


@pytest.mark.slow  # ~1.5 s: an ONNX export
def test_export_an_operator_the_opset_lacks_is_one_line(snapshot, tmp_path, capsys):
    pytest.importorskip("torch")
    from klane.config import load_preset
    from klane.models import build, save_checkpoint

    cfg = load_preset("demo")
    ckpt = save_checkpoint(tmp_path / "demo.pt", build(cfg.model), cfg.to_dict())
    before = snapshot(tmp_path)
    _refused(
        capsys,
        ["export", "--ckpt", str(ckpt), "--onnx", str(tmp_path / "m.onnx"), "--opset", "9", "--no-check"],
        "--opset 9",
    )
    assert snapshot(tmp_path) == before


def test_heuristic_set_a_word_for_a_number_names_the_parameter(sim_tree, tmp_path, capsys):
    """Already one line on the base commit ("ufunc ..." before): kept as a guard."""
    _refused(
        capsys,
        ["heuristic", "--data-root", str(sim_tree), "--out", str(tmp_path / "p"), "--set", "threshold=abc"],
        "--set threshold",
        "float",
    )
    assert not (tmp_path / "p").exists()


def test_train_overwrite_starts_over_and_resume_stays_explicit(snapshot, sim_tree, tmp_path, capsys):
    pytest.importorskip("torch")
    run = tmp_path / "run"
    args = [
        "train",
        "--config",
        "demo",
        "--data-root",
        str(sim_tree),
        "--out",
        str(run),
        "--epochs",
        "1",
        "--no-progress",
        "--set",
        "data.max_train_frames=1",
        "train.val_every=0",
        "data.workers=0",
        "train.log_every=1",
    ]
    assert main(args) == 0
    first = (run / "metrics.jsonl").read_text().splitlines()
    before = snapshot(tmp_path)
    _refused(capsys, args, str(run), "--resume", "--overwrite")  # last.pt: a run is there
    assert snapshot(tmp_path) == before
    old = {name: (run / name).read_bytes() for name in ("last.pt", "metrics.jsonl")}
    assert main([*args, "--overwrite"]) == 0
    assert len((run / "metrics.jsonl").read_text().splitlines()) == len(first)  # the new run's log only
    for name, data in old.items():  # the old run is kept beside it, not deleted
        assert (run / f"{name}.1.bak").read_bytes() == data
    _refused(capsys, ["train", "--resume", str(run), "--overwrite"], "--overwrite")


def test_eval_overwrite_that_fails_keeps_the_old_results(snapshot, sim_tree, tmp_path, capsys):
    data = tmp_path / "data"
    shutil.copytree(sim_tree, data, ignore=_BIG)
    out = tmp_path / "ev"
    args = ["eval", "--model", "heuristic", "--data-root", str(data), "--out", str(out)]
    assert main(args) == 0
    last = max(data.glob("test/bev_tensor_label_*.pickle")).stem.rsplit("_", 1)[1]
    cloud = next((data / "train").rglob(f"pc_{last}.pcd"))  # the last test frame's cloud
    cloud.write_bytes(cloud.read_bytes()[:300])  # truncated: met after the other frames were predicted
    before = snapshot(out)
    _refused(capsys, [*args, "--overwrite"], cloud.name)
    assert snapshot(out) == before  # old predictions, metrics and table as they were
    assert sorted(p.name for p in out.iterdir()) == ["metrics.json", "predictions", "table.md"]  # no staging left
