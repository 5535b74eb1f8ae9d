"""The paper's ordering on K-Lane-Sim: the heuristic, an RNF network and a GFC network trained the same short way.

    python bench/bench_paper_order.py --data-root klane-demo/data --out /tmp/paper-order [--gfc-run klane-demo/run]
    python bench/bench_paper_order.py --config sim-drives --data-root simdrives --test-root unseen --out /tmp/po

The GFC network is the `demo` preset (Proj14-GFC-T1 at CPU size; `--config sim-drives`: the shipped model's recipe,
which validates on the training tree's held-out drives); the RNF network swaps its global feature correlator for an
RNF-S13 of similar size (same projector encoder, head, optimiser, epochs, batch and seed), so the two rows differ
only in the correlator, as the paper's Table 1 rows do. `--gfc-run` / `--rnf-run` reuse finished runs of those
configs instead of training again (the demo trains exactly the first). The heuristic runs with its defaults.

Every row is scored on the test split of `--test-root` when given (a tree of drives none of the networks saw, e.g.
`klane synth unseen --frames 1000 --seed 9500 --drive-frames 2 --frame-gap 25m --test-split drives --test-fraction
0.9 --lean --no-camera`: about 900 test frames, 45 of them Occ4-6), else on the training tree's own test split. The
frames each column counts are printed under the table, so a column of three frames is seen as one.

Beside them, on the same frames, the two label-only baselines of klane.eval.baselines: the nearest training label
of the frame's own drive (what memorising the training roads scores) and a fixed prior (the mean training lane map).

Prints one Markdown table (conf/cls F1 in total and per condition, FPS; parameters and wall time of each row) and
writes it with the metrics to OUT/paper_order.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path


def _configs(data_root: str, epochs: int | None, preset: str = "demo", threads: int | None = None):
    from klane.config import apply_overrides, load_preset
    from klane.presets.demo import rnf_counterpart

    gfc = load_preset(preset)
    extra = [f"data.data_root={data_root!r}"] + (
        [f"train.epochs={epochs}", f"train.val_every={epochs}"] if epochs else []
    )
    extra += [f"train.threads={threads}"] if threads else []
    gfc = apply_overrides(gfc, extra)
    return gfc, rnf_counterpart(gfc)


def _score_network(run_dir: Path, data_root: str, out: Path, cfg) -> dict:
    from klane.io import DatasetIndex
    from klane.models import load_checkpoint
    from klane.predict.network import predict

    ckpt = run_dir / "best.pt" if (run_dir / "best.pt").exists() else run_dir / "last.pt"
    model, _ = load_checkpoint(ckpt)
    report = predict(
        model,
        DatasetIndex(data_root),
        "test",
        out,
        batch_size=cfg.eval.batch_size,
        device="cpu",
        cache_dir=cfg.data.cache_dir or None,
        warmup=1,
        compact_pillars=cfg.data.compact_pillars,
    )
    params = sum(p.numel() for p in model.parameters())
    return {"report": report, "params": params}


def _frame_counts(result) -> str:
    """How many scored frames each column of the table counts ("Total 900, Day 450, ...")."""
    from klane.eval.evaluate import condition_groups
    from klane.eval.tables import TABLE_COLUMNS

    counts = {"total": len(result.per_frame)}
    for ts in result.per_frame:
        for group in condition_groups(result.frame_conditions.get(ts, ())):
            counts[group] = counts.get(group, 0) + 1
    return ", ".join(f"{heading} {counts.get(key, 0)}" for heading, key in TABLE_COLUMNS)


@dataclasses.dataclass
class _Scored:
    """A label-only baseline's result in the place of a prediction report."""

    result: object

    @property
    def metrics(self) -> dict:
        return {"total": self.result.total}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data-root", required=True, help="a K-Lane-Sim tree (e.g. the demo's DIR/data)")
    ap.add_argument("--out", required=True, help="a new folder for the runs, predictions and paper_order.json")
    ap.add_argument("--test-root", help="score every row on this tree's test split (unseen drives) instead")
    ap.add_argument("--config", default="demo", help="the GFC preset both networks follow (demo, sim-drives)")
    ap.add_argument("--gfc-run", help="a finished run of --config to score instead of training the GFC again")
    ap.add_argument("--rnf-run", help="a finished run of the RNF counterpart to score instead of training it")
    ap.add_argument("--epochs", type=int, help="override the preset's epochs for both networks")
    ap.add_argument("--threads", type=int, help="override train.threads (e.g. 1 to train the two side by side)")
    args = ap.parse_args()

    from klane.eval.baselines import BASELINES, score_baselines
    from klane.eval.tables import render_table
    from klane.io import DatasetIndex
    from klane.predict.network import predict
    from klane.predict.predictor import HeuristicPredictor
    from klane.train import train

    out = Path(args.out)
    if out.exists() and any(out.iterdir()):
        raise SystemExit(f"{out}: exists and is not empty; pick a new folder")
    out.mkdir(parents=True, exist_ok=True)
    gfc, rnf = _configs(args.data_root, args.epochs, args.config, args.threads)
    scored = args.test_root or args.data_root
    rows = {}

    t = time.perf_counter()
    report = predict(HeuristicPredictor(), DatasetIndex(scored), "test", out / "pred-heuristic", warmup=0)
    rows["heuristic"] = {"report": report, "params": 0, "seconds": time.perf_counter() - t}
    # label-only baselines on the same frames (klane.eval.baselines): a network that memorised its training roads
    # scores like the first; the second is one fixed picture
    t = time.perf_counter()
    for key, result in score_baselines(DatasetIndex(scored), "test").items():
        rows[BASELINES[key]] = {"report": _Scored(result), "params": 0, "seconds": time.perf_counter() - t}

    for name, cfg, reuse in (
        (f"RNF (proj14-rnf-s13, {args.config}-sized)", rnf, args.rnf_run),
        (f"GFC (proj14-gfc-t1, {args.config})", gfc, args.gfc_run),
    ):
        t = time.perf_counter()
        run_dir = Path(reuse) if reuse else out / f"run-{cfg.name}"
        if not reuse:
            train(cfg, run_dir)
        row = _score_network(run_dir, scored, out / f"pred-{cfg.name}", cfg)
        row["seconds"] = time.perf_counter() - t
        row["trained_here"] = not reuse
        rows[name] = row

    table = render_table({name: row["report"].result for name, row in rows.items()})
    counts = _frame_counts(rows["heuristic"]["report"].result)
    sizes = "\n".join(f"- {name}: {row['params']:,} parameters, {row['seconds']:.0f} s" for name, row in rows.items())
    table = f"{table}\n\nframes per column ({scored}, test split): {counts}\n\n{sizes}"
    print(table)
    summary = {
        name: {
            "total": row["report"].metrics["total"],
            "conditions": row["report"].result.conditions,
            "params": row["params"],
            "seconds": row["seconds"],
        }
        for name, row in rows.items()
    }
    (out / "paper_order.json").write_text(json.dumps({"rows": summary, "table": table}, indent=2) + "\n")


if __name__ == "__main__":
    main()
