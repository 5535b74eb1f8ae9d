"""A 32-beam sensor's bag end to end: import, label in the app, train, evaluate (slow).

The recording is K-Lane-Sim's VLP-32 layout (32 beams x 1800 columns = 57600 points a cloud) with a 1280 x 720
camera, written as a ROS1 bag; nothing here knows K-Lane's 131072 points or 1920 x 1200 images.
"""

from __future__ import annotations

import io
import json

import numpy as np
import pytest
from fastapi import testclient as fastapi_testclient
from PIL import Image

import klane.io as kio
from klane import cli
from klane.bag import ImportConfig, export_bag, import_bag
from klane.io.check import check_tree

pytestmark = pytest.mark.slow


def _recording(tmp_path):
    """A VLP-32 drive with a 1280 x 720 camera, as a bag, plus the simulated tree it came from (the truth)."""
    from klane.sim import generate

    sim = generate(tmp_path / "sim", frames=6, seed=11, preset="small", sensor="vlp-32")
    for jpg in (sim / "train/seq_1/frontal_img").iterdir():
        small = Image.open(jpg).resize((1280, 720))
        buf = io.BytesIO()
        small.save(buf, format="JPEG", quality=90)
        jpg.write_bytes(buf.getvalue())
    bag = tmp_path / "vlp32.bag"
    export_bag(sim, bag)
    return sim, bag


def test_32_beam_bag_import_label_train_evaluate(tmp_path, capsys):
    from klane.app.server import create_app

    sim, bag = _recording(tmp_path)
    root = tmp_path / "KLane"
    calib = kio.read_calib(sim / "train/seq_1/calib_seq.txt")
    result = import_bag(bag, root, ImportConfig(conditions=("urban", "daylight"), calib=calib))
    assert result.frames == 6 and result.sensor.points_per_frame == 57600 and result.sensor.camera_size == (1280, 720)
    assert check_tree(root, depth="deep").ok

    # label every frame in the app, drawing the lanes the simulator knows (the app turns its labels into polylines)
    truth = fastapi_testclient.TestClient(create_app(sim), base_url="http://127.0.0.1:8765")
    app = fastapi_testclient.TestClient(create_app(root), base_url="http://127.0.0.1:8765")
    frames = app.get("/api/frames").json()["frames"]
    assert len(frames) == 6 and all(f["split"] == "unlabelled" for f in frames)
    for frame in frames:
        ts = frame["ts"]
        detail = app.get(f"/api/frames/{ts}").json()
        assert detail["calibration"] is not None
        camera = app.get(f"/api/frames/{ts}/camera.jpg")
        assert Image.open(io.BytesIO(camera.content)).size == (1280, 720)
        points = app.get(f"/api/frames/{ts}/points.bin")
        cloud = kio.read_pcd(root / "train/seq_1/pc" / f"pc_{ts}.pcd")
        returns = int(np.count_nonzero((cloud["x"] != 0) | (cloud["y"] != 0) | (cloud["z"] != 0)))
        assert len(cloud) == 57600 and points.headers["X-Point-Count"] == str(returns)  # no-return points dropped
        assert app.get(f"/api/frames/{ts}/bev.png").status_code == 200
        lanes = truth.get(f"/api/frames/{ts}/label").json()["polylines"]
        assert lanes
        saved = app.put(f"/api/frames/{ts}/label", json={"lanes": lanes, "base_version": "absent"})
        assert saved.status_code == 200, saved.text
    index = kio.DatasetIndex(root)
    assert len(index.split("train")) == 6
    assert check_tree(root).ok

    # train a slim network two epochs on the imported, labelled drive, then evaluate it and the heuristic
    run = tmp_path / "run"
    assert (
        cli.main(
            [
                "train",
                "--config",
                "demo",
                "--data-root",
                str(root),
                "--out",
                str(run),
                "--epochs",
                "1",
                "--no-progress",
                "--set",
                "train.batch_size=3",
                "train.val_every=0",
                "data.workers=0",
                "model.backbone.hidden_dim=64",
                "model.backbone.mlp_dim=64",
            ]
        )
        == 0
    )
    assert (run / "last.pt").exists()
    out = tmp_path / "eval"
    code = cli.main(
        [
            "eval",
            "--ckpt",
            str(run / "last.pt"),
            "--data-root",
            str(root),
            "--split",
            "train",
            "--out",
            str(out),
            "--device",
            "cpu",
        ]
    )
    assert code == 0
    preds = sorted(p.name for p in out.rglob("*.npz"))
    assert len(preds) == 6
    capsys.readouterr()
    heur = tmp_path / "heur"
    assert cli.main(["heuristic", "--data-root", str(root), "--split", "train", "--out", str(heur)]) == 0
    scores = tmp_path / "scores.json"
    assert (
        cli.main(
            ["evaluate", "--data-root", str(root), "--pred-dir", str(heur), "--split", "train", "--json", str(scores)]
        )
        == 0
    )
    report = json.loads(scores.read_text())
    # the heuristic finds the labelled lanes in the 32-beam clouds (38 conf F1 when written): labels, clouds and
    # the BEV grid agree
    assert report["frames"] == 6 and report["total"]["conf"] > 10.0
