"""A network on drives it never saw: fresh K-Lane-Sim seeds, per seed, beside the heuristic and two label-only
baselines on the same frames.

    python bench/bench_generalise.py --ckpt sim-drives-rnf --ckpt sim-drives --out /tmp/generalise
    python bench/bench_generalise.py --ckpt klane-demo/run/best.pt --out /tmp/g2 --data-root klane-demo/data

For every seed it synthesises a tree (``klane synth --lean --no-camera``: the default ``klane`` preset at
``--frames`` for ``--seeds``, the ``small`` preset at ``--small-frames`` for ``--small-seeds``; K-Lane's interleaved
split) and scores its test frames with
- each network (``--ckpt``, repeatable: a checkpoint file or a zoo name, e.g. ``sim-drives-rnf``, the shipped
  pre-labeller),
- the heuristic (its defaults),
- ``neighbour``: each test frame predicted with the label of the nearest training frame of its own drive (what a
  network that memorised that tree's training frames would score: klane.eval.baselines),
- ``prior``: one fixed picture, the mean training lane map of that tree, thresholded.
The network never saw any of these drives (its training tree used another seed). ``--data-root`` adds trees to
score as they are (e.g. the demo's own tree, whose test frames interleave with the frames it trained on).

Prints one Markdown table, conf/cls F1 per seed and pooled over all frames ("all unseen": the fresh seeds only),
and writes it with the figures to OUT/generalise.json.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

DEFAULT_SEEDS = (9001, 9002, 9003, 9004, 9005, 9006)
DEFAULT_SMALL_SEEDS = (9101, 9102, 9103)


def _trees(args, out: Path) -> list[tuple[str, Path, bool]]:
    """(column name, tree, unseen) of every tree to score, synthesising the fresh seeds."""
    from klane.sim import generate

    trees = []
    for preset, seeds, frames in (("klane", args.seeds, args.frames), ("small", args.small_seeds, args.small_frames)):
        for seed in seeds:
            root = out / f"{preset}-{seed}"
            if not (root / "description_frames_test.txt").exists():
                generate(
                    root,
                    frames=frames,
                    seed=seed,
                    preset=preset,
                    workers=args.workers,
                    pcd_format="binary_compressed",
                    lean=True,
                    overwrite=root.exists(),
                )
            trees.append((f"{preset} {seed}", root, True))
    for given in args.data_root:
        trees.append((Path(given).name or str(given), Path(given), False))
    return trees


def _score_tree(models: dict, root: Path, out: Path, batch_size: int) -> dict:
    """{row: EvalResult} on the tree's test split."""
    from klane.eval.baselines import score_baselines
    from klane.io import DatasetIndex
    from klane.predict.network import predict
    from klane.predict.predictor import HeuristicPredictor

    index = DatasetIndex(root)
    rows = {}
    for key, model in models.items():
        rows[key] = predict(
            model,
            index,
            "test",
            out / f"pred-{key}",
            batch_size=batch_size,
            device="cpu",
            warmup=0,
            compact_pillars=True,
        ).result
    rows["heuristic"] = predict(HeuristicPredictor(), index, "test", out / "pred-heuristic", warmup=0).result
    rows.update(score_baselines(index, "test"))
    return rows


def _pooled(results: list) -> dict:
    from klane.eval.evaluate import aggregate

    per_frame, conds = {}, {}
    for k, result in enumerate(results):
        for ts, scores in result.per_frame.items():
            per_frame[f"{k}:{ts}"] = scores
            conds[f"{k}:{ts}"] = result.frame_conditions.get(ts, ())
    return aggregate(per_frame, conds).total


def _cell(total: dict) -> str:
    return f"{total['conf']:.1f}/{total['cls']:.1f}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--ckpt",
        action="append",
        default=[],
        help="checkpoint file or zoo name (sim-drives-rnf), repeatable; none: the heuristic and baselines only",
    )
    ap.add_argument("--out", required=True, help="folder for the trees, predictions and generalise.json")
    ap.add_argument("--seeds", type=int, nargs="*", default=list(DEFAULT_SEEDS), help="fresh seeds, --preset klane")
    ap.add_argument("--frames", type=int, default=32, help="frames of each klane-preset tree (default 32)")
    ap.add_argument("--small-seeds", type=int, nargs="*", default=list(DEFAULT_SMALL_SEEDS), help="fresh seeds, small")
    ap.add_argument("--small-frames", type=int, default=12, help="frames of each small-preset tree (default 12)")
    ap.add_argument("--data-root", action="append", default=[], help="also score this tree as it is (repeatable)")
    ap.add_argument("--workers", type=int, default=1, help="synthesis worker processes")
    ap.add_argument("--batch-size", type=int, default=4)
    args = ap.parse_args()

    from klane.models import load_checkpoint

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    models, names = {}, {}
    for k, given in enumerate(args.ckpt):
        models[f"network{k}"], ckpt = load_checkpoint(given)
        names[f"network{k}"] = f"network ({given}, {ckpt['config']['model']['name']})"
    names.update(
        heuristic="heuristic",
        neighbour="nearest training label (same drive)",
        prior="fixed prior (mean training lane map)",
    )
    t0 = time.perf_counter()
    trees = _trees(args, out)
    synth_s = time.perf_counter() - t0
    columns, results = [], {}
    for column, root, unseen in trees:
        rows = _score_tree(models, root, out / column.replace(" ", "-"), args.batch_size)
        columns.append((column, rows[next(iter(rows))].frames, unseen))
        for row, result in rows.items():
            results.setdefault(row, []).append(result)
    unseen_k = [k for k, (_, _, unseen) in enumerate(columns) if unseen]
    head = ["model", *(f"{c} ({n} fr.)" for c, n, _ in columns), f"all unseen ({sum(columns[k][1] for k in unseen_k)})"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    figures = {}
    for row, res in results.items():
        pooled = _pooled([res[k] for k in unseen_k]) if unseen_k else None
        cells = [_cell(r.total) for r in res] + [_cell(pooled) if pooled else ""]
        lines.append("| " + " | ".join([names[row], *cells]) + " |")
        figures[row] = {"per_tree": {c: r.total for (c, _, _), r in zip(columns, res)}, "unseen": pooled}
    table = "\n".join(lines)
    print(table)
    print(
        f"\nconf/cls F1 on the test frames of each tree; synthesis {synth_s:.0f} s, total "
        f"{time.perf_counter() - t0:.0f} s"
    )
    (out / "generalise.json").write_text(
        json.dumps({"ckpt": args.ckpt, "figures": figures, "table": table}, indent=2) + "\n"
    )


if __name__ == "__main__":
    main()
