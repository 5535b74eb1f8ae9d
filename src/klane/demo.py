"""`klane demo`: synthesise a small K-Lane-Sim tree, train the CPU-sized LLDN-GFC of klane/presets/demo.py on it,
evaluate on the synthetic test split, and draw pictures. Re-running on the same folder resumes / reuses work.

Folder layout: DIR/data (the synthetic tree + .klane_cache), DIR/run (the training run), DIR/predictions,
DIR/metrics.json (klane evaluate's schema plus fps and gflops), DIR/table.md, DIR/pictures/ (bev_<ts>.png,
camera_<ts>.jpg, training_curve.png),
DIR/demo.json (timings of every stage and the settings used).
"""

from __future__ import annotations

import json
import logging
import os
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch
from PIL import Image
from torch.utils.data import DataLoader

from klane import sim, vis
from klane.atomic import atomic_write_bytes, atomic_write_text
from klane.config import apply_overrides, load_preset
from klane.data import build_dataset
from klane.data.batches import input_kind
from klane.eval.baselines import BASELINES, score_baselines
from klane.eval.tables import render_table
from klane.geometry.bev import render_bev_image
from klane.io import TEST_DESCRIPTIONS, DatasetIndex, read_label, read_pcd
from klane.io.prediction import read_prediction
from klane.models import build, load_checkpoint
from klane.models.checkpoint import read_checkpoint
from klane.predict.network import predict
from klane.train import resume, train
from klane.vis.panels import reading_bev, render_camera_pair, render_prediction_bev, training_curve

log = logging.getLogger(__name__)


@dataclass
class DemoResult:
    out_dir: Path
    metrics: dict
    table: str
    timings: dict
    pictures: list[Path]


def _synthesise(data_dir: Path, frames: int, seed: int, workers: int) -> None:
    done = data_dir / TEST_DESCRIPTIONS
    if done.exists():
        log.info("reusing the synthetic data in %s", data_dir)
        return
    sim.generate(
        data_dir,
        frames=frames,
        seed=seed,
        preset="small",
        workers=workers,
        pcd_format="binary",
        camera=True,
        overwrite=True,
        progress=True,
    )


def _warm_cache(cfg, kind: str, workers: int) -> None:
    """Preprocess every frame once (parallel workers) so training epochs read only the exact cache."""
    for split in (cfg.data.train_split, cfg.data.val_split):
        ds = build_dataset(cfg.data, split, kind)
        loader = DataLoader(
            ds,
            batch_size=1,
            num_workers=workers,
            collate_fn=lambda items: None,
            generator=torch.Generator().manual_seed(0),
        )
        for _ in loader:
            pass


def _curve(run_dir: Path, path: Path) -> Path:
    rows = [json.loads(x) for x in (run_dir / "metrics.jsonl").read_text().splitlines() if x.strip()]
    return atomic_write_bytes(path, vis.figure_png(training_curve(rows)))


def _pictures(index, pred_dir: Path, out: Path, count: int) -> list[Path]:
    """bev_<ts>.png (BEV | ground truth | prediction) and camera_<ts>.jpg (ground truth above the prediction) of
    the first ``count`` labelled test frames; the drawing is klane.vis.panels'."""
    written = []
    records = [r for r in index.split("test") if r.has("label") and r.has("pc")][:count]
    for record in records:
        pred = read_prediction(pred_dir / f"{record.ts}.npz")
        label = read_label(record.paths["label"])
        base = reading_bev(render_bev_image(read_pcd(record.paths["pc"])))  # (1152, 576, 3) label orientation
        bev = render_prediction_bev(base, label, pred["conf"], pred["cls"])
        written.append(vis.save_png(out / f"bev_{record.ts}.png", bev))
        calib = index.calibration(record.seq)
        if record.has("frontal_img") and calib is not None:
            img = np.asarray(Image.open(record.paths["frontal_img"]).convert("RGB"))
            pair = render_camera_pair(img, calib, label, pred["conf"], pred["cls"])
            written.append(vis.save_jpeg(out / f"camera_{record.ts}.jpg", pair))
    return written


UNSEEN_SEED_OFFSET = 7000  # the unseen-drive tree's seed: the demo's seed + this (another seed: other roads)


def _score_rows(model, index, cfg, with_network: bool = True) -> dict:
    """{row: EvalResult} on the test split of ``index``: the network, the heuristic and the label-only baselines."""
    from klane.predict.predictor import HeuristicPredictor

    rows = {}
    if with_network:
        rows[f"{cfg.model.name} (demo)"] = predict(
            model, index, "test", None, batch_size=cfg.eval.batch_size, device="cpu", warmup=0, compact_pillars=True
        ).result
    rows["heuristic"] = predict(HeuristicPredictor(), index, "test", None, warmup=0).result
    try:
        rows.update({BASELINES[k]: r for k, r in score_baselines(index, "test").items()})
    except ValueError:  # a tree without a labelled training frame
        pass
    return rows


def _unseen(out: Path, model, cfg, seed: int, frames: int) -> tuple[dict, int]:
    """The demo network on drives it never saw: a fresh ``klane``-preset tree (K-Lane's mix, lean) of ``frames``
    frames, scored beside the heuristic and the baselines on its test frames. Returns ({row: EvalResult}, seed)."""
    root = out / "unseen"
    unseen_seed = seed + UNSEEN_SEED_OFFSET
    if not (root / TEST_DESCRIPTIONS).exists():
        sim.generate(
            root,
            frames=frames,
            seed=unseen_seed,
            preset="klane",
            workers=max(1, os.cpu_count() or 1),
            pcd_format="binary_compressed",
            lean=True,
            overwrite=root.exists(),
        )
    index = DatasetIndex(root)
    if not [r for r in index.split("test") if r.has("label")]:
        return {}, unseen_seed
    return _score_rows(model, index, cfg), unseen_seed


def run_demo(
    out_dir: str | os.PathLike,
    frames: int = 80,
    epochs: int | None = None,
    seed: int = 2021,
    pictures: int = 3,
    overrides: tuple[str, ...] = (),
    unseen_frames: int = 32,
) -> DemoResult:
    """Synthesise ``frames`` frames (about half become the test split), train, evaluate, draw; then score the network
    on ``unseen_frames`` frames of drives it never saw (another seed, the ``klane`` preset; 0: skip).

    Returns:
        DemoResult with the benchmark JSON, the Markdown table, stage timings (s) and the picture paths.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    data_dir, run_dir = out / "data", out / "run"
    timings: dict[str, float] = {}
    start = time.perf_counter()
    cfg = load_preset("demo")
    # the demo keeps its input cache inside its own folder (a training run's default is the user cache folder)
    cfg = replace(cfg, data=replace(cfg.data, data_root=str(data_dir), cache_dir=str(data_dir / ".klane_cache")))
    cfg = apply_overrides(cfg, list(overrides))
    if epochs is not None:
        cfg = replace(cfg, train=replace(cfg.train, epochs=epochs))

    t = time.perf_counter()
    _synthesise(data_dir, frames, seed, workers=max(1, os.cpu_count() or 1))
    timings["synthesise_s"] = time.perf_counter() - t

    t = time.perf_counter()
    kind = input_kind(build(cfg.model), cfg.data.input)
    _warm_cache(cfg, kind, workers=max(1, os.cpu_count() or 1))
    timings["preprocess_s"] = time.perf_counter() - t

    t = time.perf_counter()
    if (run_dir / "last.pt").exists():
        state_epoch = read_checkpoint(run_dir / "last.pt")["epoch"]
        if state_epoch < cfg.train.epochs:
            resume(run_dir)
    else:
        train(cfg, run_dir)
    timings["train_s"] = time.perf_counter() - t

    t = time.perf_counter()
    ckpt = run_dir / "best.pt" if (run_dir / "best.pt").exists() else run_dir / "last.pt"
    model, _ = load_checkpoint(ckpt)
    index = DatasetIndex(data_dir)
    report = predict(
        model,
        index,
        "test",
        out / "predictions",
        batch_size=cfg.eval.batch_size,
        device="cpu",
        cache_dir=str(data_dir / ".klane_cache"),
        warmup=1,
        progress=True,
        compact_pillars=cfg.data.compact_pillars,
    )
    timings["evaluate_s"] = time.perf_counter() - t

    t = time.perf_counter()
    pics = _pictures(index, out / "predictions", out / "pictures", pictures)
    pics.append(_curve(run_dir, out / "pictures" / "training_curve.png"))
    timings["pictures_s"] = time.perf_counter() - t

    # beside the network on the same frames: the heuristic and the label-only baselines (klane.eval.baselines), on
    # the demo's interleaved test frames and on unseen drives
    t = time.perf_counter()
    rows = {f"{cfg.model.name} (demo)": report.result, **_score_rows(model, index, cfg, with_network=False)}
    unseen, unseen_seed = _unseen(out, model, cfg, seed, unseen_frames) if unseen_frames else ({}, None)
    timings["compare_s"] = time.perf_counter() - t
    timings["total_s"] = time.perf_counter() - start
    table = (
        f"On the demo's test split ({report.frames} frames interleaved with its training frames, the roads it "
        f"trained on):\n\n{render_table(rows)}"
    )
    if unseen:
        n = next(iter(unseen.values())).frames
        table += (
            f"\n\nOn unseen drives ({n} test frames of `klane synth --frames {unseen_frames} --seed {unseen_seed}`, "
            f"the klane preset):\n\n{render_table(unseen)}"
        )
    atomic_write_text(out / "metrics.json", json.dumps(report.metrics, indent=2) + "\n")
    atomic_write_text(out / "table.md", table + "\n")
    summary = {
        "frames": frames,
        "test_frames": report.frames,
        "checkpoint": str(ckpt),
        "config": cfg.to_dict(),
        "timings_s": {k: round(v, 2) for k, v in timings.items()},
        "total": report.metrics["total"],
        "compared": {name: r.total for name, r in rows.items()},
        "unseen": {
            "seed": unseen_seed,
            "frames": next(iter(unseen.values())).frames if unseen else 0,
            "rows": {name: r.total for name, r in unseen.items()},
        },
        "fps_cpu": report.fps,
        "gflops": report.gflops,
    }
    atomic_write_text(out / "demo.json", json.dumps(summary, indent=2) + "\n")
    return DemoResult(out, report.metrics, table, timings, pics)
