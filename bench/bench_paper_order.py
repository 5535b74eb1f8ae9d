"""The paper's ordering on K-Lane-Sim: the heuristic, an RNF network and a GFC network trained the same short way.

    python bench/bench_paper_order.py --data-root klane-demo/data --out /tmp/paper-order [--gfc-run klane-demo/run]

The GFC network is the `demo` preset (Proj14-GFC-T1 at CPU size); the RNF network swaps its global feature
correlator for an RNF-S13 of similar size (same projector encoder, head, optimiser, epochs, batch and seed), so the
two rows differ only in the correlator, as the paper's Table 1 rows do. `--gfc-run` reuses a finished demo run
instead of training the GFC again (the demo trains exactly that). The heuristic runs with its defaults.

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

RNF_WIDTHS = (8, 8, 16, 32, 32)  # sized so that the RNF network has about as many parameters as the demo's GFC


def _configs(data_root: str, epochs: int | None):
    from klane.config import apply_overrides, load_preset, model_config

    gfc = load_preset("demo")
    extra = [f"data.data_root={data_root!r}"] + (
        [f"train.epochs={epochs}", f"train.val_every={epochs}"] if epochs else []
    )
    gfc = apply_overrides(gfc, extra)
    rnf_model = model_config(
        "proj14-rnf-s13",
        encoder=dataclasses.asdict(gfc.model.encoder),
        backbone={"widths": RNF_WIDTHS},
        head=dataclasses.asdict(gfc.model.head),
    )
    rnf = dataclasses.replace(gfc, name="demo-rnf", model=rnf_model)
    return gfc, rnf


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
    ap.add_argument("--gfc-run", help="a finished `demo` run folder to score instead of training the GFC again")
    ap.add_argument("--epochs", type=int, help="override the demo preset's epochs for both networks")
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
    gfc, rnf = _configs(args.data_root, args.epochs)
    rows = {}

    t = time.perf_counter()
    report = predict(HeuristicPredictor(), DatasetIndex(args.data_root), "test", out / "pred-heuristic", warmup=0)
    rows["heuristic"] = {"report": report, "params": 0, "seconds": time.perf_counter() - t}
    # label-only baselines on the same frames (klane.eval.baselines): a network that memorised its training roads
    # scores like the first; the second is one fixed picture
    t = time.perf_counter()
    for key, result in score_baselines(DatasetIndex(args.data_root), "test").items():
        rows[BASELINES[key]] = {"report": _Scored(result), "params": 0, "seconds": time.perf_counter() - t}

    for name, cfg, reuse in (
        ("RNF (proj14-rnf-s13, demo-sized)", rnf, None),
        ("GFC (proj14-gfc-t1, the demo)", gfc, args.gfc_run),
    ):
        t = time.perf_counter()
        run_dir = Path(reuse) if reuse else out / f"run-{cfg.name}"
        if not reuse:
            train(cfg, run_dir)
        row = _score_network(run_dir, args.data_root, out / f"pred-{cfg.name}", cfg)
        row["seconds"] = time.perf_counter() - t
        row["trained_here"] = not reuse
        rows[name] = row

    table = render_table({name: row["report"].result for name, row in rows.items()})
    sizes = "\n".join(f"- {name}: {row['params']:,} parameters, {row['seconds']:.0f} s" for name, row in rows.items())
    table = f"{table}\n\n{sizes}"
    print(table)
    summary = {
        name: {"total": row["report"].metrics["total"], "params": row["params"], "seconds": row["seconds"]}
        for name, row in rows.items()
    }
    (out / "paper_order.json").write_text(json.dumps({"rows": summary, "table": table}, indent=2) + "\n")


if __name__ == "__main__":
    main()
