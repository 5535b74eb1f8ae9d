"""klane eval: run a checkpoint (or the heuristic baseline) over a split, write predictions, the table and JSON."""

from __future__ import annotations

import argparse
import json
import logging
import os
import shutil
from pathlib import Path

from klane.atomic import atomic_write_text
from klane.config import PRECISIONS, check_field
from klane.constants import LABELLED_SPLITS
from klane.errors import InputError, KlaneError
from klane.eval.tables import COLUMN_LEGEND
from klane.io import DatasetIndex
from klane.outputs import StagedSwap, check_output_folder, foreign_files, staging_inside

log = logging.getLogger(__name__)

# What klane eval writes in --out, in the order they are swapped in: metrics.json last (the commit point).
OUTPUTS = ("predictions", "table.md", "metrics.json")

NAME = "eval"
HELP = "evaluate a checkpoint on a split: prediction npz per frame, Table-1 Markdown + JSON with FPS and GFLOPs"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--ckpt", help="klane checkpoint (best.pt, last.pt, convert-official output) or zoo name")
    parser.add_argument(
        "--model",
        default="ckpt",
        choices=["ckpt", "heuristic"],
        help="'heuristic' runs klane.heuristic.HeuristicDetector instead of a network",
    )
    parser.add_argument("--data-root", required=True, help="K-Lane tree")
    parser.add_argument(
        "--split", default="test", choices=LABELLED_SPLITS, help="labelled split to score (default test)"
    )
    parser.add_argument(
        "--out",
        help="output folder (default: eval-<split> next to the checkpoint; required with "
        "--model heuristic, which has no checkpoint folder)",
    )
    parser.add_argument(
        "--batch-size",
        type=int,
        default=1,
        help="frames per forward pass (default 1, as the FPS of the paper is measured)",
    )
    parser.add_argument("--device", default=None, help="cpu | cuda (default: cuda when available)")
    parser.add_argument(
        "--workers",
        type=int,
        default=0,
        help="DataLoader worker processes that read and prepare frames (default 0: in this process)",
    )
    parser.add_argument("--no-fuse", action="store_true", help="evaluate the unfused model")
    parser.add_argument(
        "--precision",
        default="fp32",
        choices=PRECISIONS,
        help="fp32 (default: the published evaluation's numbers) or bf16 / fp16 autocast (faster on "
        "GPUs; changes some decoded cells, see docs/gpu.md)",
    )
    parser.add_argument("--max-frames", type=int, default=None, help="only the first N frames of the split")
    parser.add_argument(
        "--overwrite",
        action="store_true",
        help="replace the metrics, table and predictions of an earlier evaluation in --out (its old "
        "predictions are replaced as a whole once the new ones are complete: none stays behind)",
    )


def _results_swap(out: Path) -> StagedSwap:
    """How eval writes --out: predictions, table and metrics built in ``OUT/.klane-eval-new`` and swapped in as one
    (metrics.json, the commit point, leaves first and comes back last: never beside another run's predictions)."""
    return StagedSwap(out, staging_inside(out, "eval"), "klane eval")


def _remove_legacy_leftovers(out: Path) -> None:
    """Earlier klane versions staged predictions in ``OUT/.predictions.<random>.new`` (old ones went to ``.old``),
    which a kill left behind for good: remove those that hold prediction files only."""
    for folder in [*out.glob(".predictions.*.new"), *out.glob(".predictions.*.old")]:
        inner = folder / "predictions" if folder.suffix == ".old" else folder
        if folder.is_symlink() or not folder.is_dir() or foreign_files(inner, ("*.npz",)):
            continue
        if folder.suffix == ".old" and any(p != inner for p in folder.iterdir()):
            continue
        log.warning("removing %s, left by an interrupted klane eval", folder)
        shutil.rmtree(folder)


def _refuse_foreign_predictions(out: Path) -> None:
    if foreign := foreign_files(out / "predictions", ("*.npz",)):
        raise ValueError(f"{foreign[0]}: not written by klane eval; refusing to replace {out / 'predictions'}")


def run(args: argparse.Namespace) -> int:
    check_field("eval.batch_size", args.batch_size, "--batch-size")  # the config's ranges, before torch
    check_field("data.max_val_frames", args.max_frames, "--max-frames")
    check_field("data.workers", args.workers, "--workers")
    if args.model != "heuristic" and not args.ckpt:
        raise ValueError("give --ckpt CKPT (or --model heuristic)")
    if args.model == "heuristic" and not args.out:  # no checkpoint folder to write beside: never the current folder
        raise ValueError("--model heuristic needs --out DIR (where its predictions, table.md and metrics.json go)")
    out = Path(args.out or Path(args.ckpt).parent / f"eval-{args.split}")
    if int(os.environ.get("WORLD_SIZE", "1")) > 1:  # under torchrun: the frames sharded over the ranks
        return _run_sharded(args, out)
    swap = _results_swap(out)
    swap.recover()  # what a killed eval left: finished (it was swapping) or removed (it was predicting)
    if out.is_dir():
        _remove_legacy_leftovers(out)
    check_output_folder(out, OUTPUTS[::-1], overwrite=args.overwrite)  # before loading and predicting
    _refuse_foreign_predictions(out)
    options = {"batch_size": args.batch_size, "workers": args.workers, "progress": True, "max_frames": args.max_frames}
    if args.model == "heuristic":  # no torch on this road
        from klane.predict.predictor import HeuristicPredictor
        from klane.predict.split import report_split

        def report_of(folder: Path):
            return report_split(HeuristicPredictor(), index, args.split, folder, **options)
    else:
        from klane.models import load_checkpoint  # torch: only when the command runs a network
        from klane.predict.network import predict

        model = load_checkpoint(args.ckpt)[0]

        def report_of(folder: Path):
            return predict(
                model,
                index,
                args.split,
                folder,
                device=args.device,
                fuse=not args.no_fuse,
                precision=args.precision,
                **options,
            )

    index = DatasetIndex(args.data_root)
    with swap:  # an error before the swap removes the staging folder (and an --out it created): OUT as it was
        staged = swap.start(OUTPUTS)
        report = report_of(staged / "predictions")
        atomic_write_text(staged / "table.md", f"{report.table}\n\n{COLUMN_LEGEND}\n")
        atomic_write_text(staged / "metrics.json", json.dumps(report.metrics, indent=2) + "\n")
        _refuse_foreign_predictions(out)  # again: the old predictions are deleted after the swap
        swap.finish()
    print(f"{report.table}\n{COLUMN_LEGEND}")
    fps = "n/a" if report.fps is None else f"{report.fps:.2f}"
    gflops = "n/a" if report.gflops is None else f"{report.gflops:.1f}"
    print(f"{report.frames} frames; FPS {fps}; GFLOPs {gflops}; wrote {out}/metrics.json, table.md, predictions/")
    return 0


def _run_sharded(args: argparse.Namespace, out: Path) -> int:
    """``torchrun --nproc-per-node K -m klane eval ...``: rank r predicts frames r, r+K, ... into the one staging
    folder rank 0 made, each rank scores its own frames, and rank 0 puts the per-frame scores back in the split's
    order (klane.eval.evaluate.aggregate), so predictions, table.md and metrics.json are a single process's (FPS:
    the frames over the ranks' summed prediction time, one process's rate). A failure on any rank fails every rank
    (no rank waits for a peer that gave up) and leaves --out as it was."""
    import torch
    import torch.distributed as dist

    from klane.models.runtime import pick_device

    rank, world = int(os.environ.get("RANK", "0")), int(os.environ["WORLD_SIZE"])
    device = pick_device(args.device, local_rank=int(os.environ.get("LOCAL_RANK", "0")))  # this rank's GPU, as train
    if device.type == "cuda":
        torch.cuda.set_device(device)
    args.device = str(device)
    dist.init_process_group("gloo")  # a few small objects: gloo on CPU and GPU machines alike
    try:
        return _sharded(args, out, rank, world, dist)
    finally:
        dist.destroy_process_group()


def _sharded(args, out: Path, rank: int, world: int, dist) -> int:
    from klane.eval.evaluate import aggregate
    from klane.eval.lanes import aggregate_lanes
    from klane.predict.split import eval_table

    def broadcast(obj):
        box = [obj]
        dist.broadcast_object_list(box, src=0)
        return box[0]

    def gather(obj):
        box = [None] * world
        dist.all_gather_object(box, obj)
        return box

    swap = _results_swap(out)
    if rank != 0:
        refusal, staged = broadcast(None)
        if refusal:
            raise ValueError(refusal)
        local = _predict_shard(args, Path(staged), rank, world)
        gather(local)
        if local["error"]:
            raise (InputError if local["input"] else RuntimeError)(local["error"])
        return 0
    try:
        swap.recover()
        if out.is_dir():
            _remove_legacy_leftovers(out)
        check_output_folder(out, OUTPUTS[::-1], overwrite=args.overwrite)
        _refuse_foreign_predictions(out)
    except (ValueError, OSError) as exc:
        broadcast((str(exc), None))
        raise
    with swap:
        staged = swap.start(OUTPUTS)
        broadcast((None, str(staged)))
        local = _predict_shard(args, staged, rank, world)
        shards = gather(local)
        for r, shard in enumerate(shards):
            if shard["error"]:
                kind = InputError if shard["input"] else RuntimeError  # bad input: one line, exit 2
                raise kind(f"klane eval rank {r}: {shard['error']}")
        order = [r.ts for r in DatasetIndex(args.data_root).split(args.split) if r.has("label")]
        per_frame = {ts: score for s in shards for ts, score in s["per_frame"].items()}
        conditions = {ts: c for s in shards for ts, c in s["conditions"].items()}
        kept = {ts: conditions[ts] for ts in order if ts in per_frame}
        result = aggregate(
            {ts: per_frame[ts] for ts in order if ts in per_frame},
            kept,
            [ts for ts in order if any(ts in s["missing"] for s in shards)],
        )
        lane_frames = {ts: f for s in shards for ts, f in s["lane_frames"].items()}
        result.lanes = aggregate_lanes({ts: lane_frames[ts] for ts in kept if ts in lane_frames}, kept)
        frames, seconds = sum(s["frames"] for s in shards), sum(s["seconds"] for s in shards)
        fps = frames / seconds if seconds > 0 else None
        result.fps = None if fps is None else round(fps, 3)
        data = dict(result.to_json())
        data["fps"], data["gflops"] = result.fps, local["gflops"]
        table = eval_table(result, local["name"])
        atomic_write_text(staged / "table.md", f"{table}\n\n{COLUMN_LEGEND}\n")
        atomic_write_text(staged / "metrics.json", json.dumps(data, indent=2) + "\n")
        _refuse_foreign_predictions(out)
        swap.finish()
    print(f"{table}\n{COLUMN_LEGEND}")
    shown = "n/a" if fps is None else f"{fps:.2f}"
    print(f"{frames} frames on {world} ranks; FPS {shown} a process; wrote {out}/metrics.json, table.md, predictions/")
    return 0


def _predict_shard(args, staged: Path, rank: int, world: int) -> dict:
    """This rank's frames predicted into ``staged/predictions`` and scored, as plain data for the gather (an error
    as its message: every rank reaches the gather)."""
    from klane.models import load_checkpoint
    from klane.predict.network import NetworkPredictor, network_gflops
    from klane.predict.predictor import HeuristicPredictor
    from klane.predict.split import run_split

    try:
        if args.model == "heuristic":
            predictor, gflops = HeuristicPredictor(), None
        else:
            net = load_checkpoint(args.ckpt)[0]
            predictor = NetworkPredictor(net, device=args.device, fuse=not args.no_fuse, precision=args.precision)
            gflops = network_gflops(predictor) if rank == 0 else None
        done = run_split(
            predictor,
            DatasetIndex(args.data_root),
            args.split,
            staged / "predictions",
            batch_size=args.batch_size,
            workers=args.workers,
            warmup=3,
            max_frames=args.max_frames,
            progress=rank == 0,
            shard=(rank, world),
        )
    except Exception as exc:  # noqa: BLE001 - reported by every rank after the gather
        bad_input = isinstance(exc, (KlaneError, ValueError, FileNotFoundError, PermissionError))
        return {"error": str(exc) if bad_input else f"{type(exc).__name__}: {exc}", "input": bad_input}
    result = done.result
    return {
        "error": None,
        "input": False,
        "per_frame": result.per_frame,
        "conditions": result.frame_conditions,
        "missing": list(result.missing),
        "lane_frames": result.lane_frames,
        "frames": len(done.predicted),
        "seconds": done.seconds,
        "gflops": None if gflops is None else round(gflops, 3),
        "name": predictor.name,
    }
