"""The README's "Your own data" section end to end, its commands as written (slow): import two drives, label
every frame through the app's API, check, make test frames with klane split, train, evaluate.

Each `klane ...` command is read from the README, run from a fresh folder with the relative paths it names. One
change, said here: training swaps the README's proj28-gfc-t3 for the slim demo network for one epoch (options
appended to the README's command), so that it takes seconds on a CPU.
"""

from __future__ import annotations

import json
import re
import shlex
from pathlib import Path

import pytest

import klane.io as kio
from klane import cli
from klane.bag import export_bag
from klane.io.check import check_tree

fastapi_testclient = pytest.importorskip("fastapi.testclient")
pytestmark = pytest.mark.slow

README = Path(__file__).resolve().parents[2] / "README.md"
# the demo network, one epoch, validated as proj28-gfc-t3 is (train frames held out, not the test split)
BRIEF = [
    "--epochs",
    "1",
    "--no-progress",
    "--set",
    "train.batch_size=2",
    "data.workers=0",
    "data.val_split=heldout",
    "model.backbone.hidden_dim=64",
    "model.backbone.mlp_dim=64",
]


def readme_commands() -> list[list[str]]:
    """The `klane ...` code spans of the README's "Your own data" section, in order, as argument lists."""
    text = README.read_text(encoding="utf-8")
    section = text.split("## Your own data", 1)[1].split("\n## ", 1)[0]
    return [shlex.split(c)[1:] for c in re.findall(r"`(klane [^`]+)`", section)]


def _command(commands, name: str) -> list[str]:
    return next(c for c in commands if c[0] == name)


def test_the_readme_section_runs_as_written(tmp_path, monkeypatch, capsys):
    from klane.app.server import create_app
    from klane.sim import generate

    commands = readme_commands()
    assert [c[0] for c in commands] == ["import-bag", "app", "check", "split", "train", "eval", "export-bag"]
    sims = [generate(tmp_path / f"sim{k}", frames=4, seed=20 + k, preset="small") for k in (1, 2)]
    work = tmp_path / "fresh"
    work.mkdir()
    monkeypatch.chdir(work)
    (work / "calib_seq.txt").write_bytes((sims[0] / "train/seq_1/calib_seq.txt").read_bytes())
    export_bag(sims[0], work / "drive.bag")
    export_bag(sims[1], work / "drive2.bag")

    # 1. import: the README's command, then a second drive with --append as it says
    imp = _command(commands, "import-bag")
    assert cli.main(imp) == 0
    assert cli.main([*imp[:1], "drive2.bag", *imp[2:], "--append"]) == 0
    root = Path(imp[2])
    assert root == Path("mydata") and sorted(p.name for p in (root / "train").iterdir()) == ["seq_1", "seq_2"]

    # 2. label every frame through the API the app's page uses, with the lanes the simulator knows
    assert _command(commands, "app")[1:] == ["--data-root", "mydata"]
    app = fastapi_testclient.TestClient(create_app(root), base_url="http://127.0.0.1:8765")
    truths = [fastapi_testclient.TestClient(create_app(s), base_url="http://127.0.0.1:8765") for s in sims]
    frames = app.get("/api/frames").json()["frames"]
    assert len(frames) == 8 and all(f["split"] == "unlabelled" for f in frames)
    for frame in frames:
        truth = truths[int(frame["seq"].split("_")[1]) - 1]
        lanes = truth.get(f"/api/frames/{frame['ts']}/label").json()["polylines"]
        saved = app.put(f"/api/frames/{frame['ts']}/label", json={"lanes": lanes, "base_version": "absent"})
        assert saved.status_code == 200, saved.text

    # 3. check, 4. split: the second drive becomes the test split
    assert cli.main(_command(commands, "check")) == 0
    assert cli.main(_command(commands, "split")) == 0
    index = kio.DatasetIndex(root)
    assert {f.seq for f in index.split("test")} == {"seq_2"} and len(index.split("test")) == 4
    assert {f.seq for f in index.split("train")} == {"seq_1"}
    assert all("occ0" in f.conditions and "urban" in f.conditions for f in index.split("test"))
    assert check_tree(root).ok

    # 5. train (briefly) and evaluate the best.pt it names
    train = _command(commands, "train")
    train[train.index("--config") + 1] = "demo"
    assert cli.main([*train, *BRIEF]) == 0
    assert (Path("runs/mine") / "best.pt").exists()
    run = json.loads((Path("runs/mine") / "run.json").read_text())
    assert (run["val_split"], run["train_frames"], run["val_frames"]) == ("heldout", 3, 1)  # seq_1's last frame
    capsys.readouterr()
    assert cli.main([*_command(commands, "eval"), "--device", "cpu"]) == 0
    out = capsys.readouterr().out
    assert "total" in out.lower(), out

    # 6. the lanes over the cloud in a viewer: the README's export-bag, read back
    assert cli.main(_command(commands, "export-bag")) == 0, capsys.readouterr().err
    from rosbags.highlevel import AnyReader

    with AnyReader([Path(_command(commands, "export-bag")[2])]) as reader:
        topics = {c.topic for c in reader.connections}
    assert "/klane/lanes" in topics and "/tf_static" in topics, topics
