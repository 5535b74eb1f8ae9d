"""The sighted labeller's eyes without a browser: the lanes it sees on the accumulated BEV, scored against the truth.

    python bench/bench_sighted.py [--seeds 7,2,18] [--frames 6] [--span 3] [--json FILE]
    python bench/bench_sighted.py --replay DIR      # the plans of frames the browser bench saved (KLANE_SIGHTED_DUMP)

For each seed, the ``--frames``-frame K-Lane-Sim sequence that ``bench/bench_labelling.py --seed`` labels (one
sequence of the ``small`` preset, its labels kept as the truth) is shown the way ``klane app`` shows it after ``b``:
the labelling view of each frame with ``--span`` frames each side registered by the ego motion
(``klane.app.motion.accumulated_png``, the very picture the page draws). Its coloured pixels become the dots the
browser bench's labeller reads (``bench_labelling.pixels_to_points`` with the page's own rule: red or green above
24, not grey), and ``bench_labelling.seen_lanes`` turns them into lanes. Printed per frame: conf F1 of those lanes
(rasterised as a save would) against the truth near (x <= 20 m) and far, each lane's F1 and the lanes seen that the
truth lacks; then per seed. These are the lanes a scratch frame gets, in about a second a frame: the place to try a
change to the labeller on many drives before a browser run.

``--replay DIR`` reads the npz files the browser bench writes with ``KLANE_SIGHTED_DUMP=DIR`` (the dots, the lanes
on screen and the truth of each frame) and prints, per frame, the actions ``bench_labelling.sighted_plan`` takes
now and, per lane, its F1 before, as seen and after those actions.
"""

from __future__ import annotations

import argparse
import io
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT / "src"), str(ROOT)]


def view_points(rgb: np.ndarray) -> np.ndarray:
    """(N, 3) x, y metres and brightness of an (H, W, 3) labelling view, by the page's rule (PAINT_JS): a pixel
    whose red or green is above 24 and that is not grey is a dot."""
    from bench.bench_labelling import pixels_to_points

    rgb = rgb.astype(np.int64)
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    dot = ((r > 24) | (g > 24)) & ~((r == g) & (g == b))
    idx = np.flatnonzero(dot.ravel())
    if not len(idx):
        return np.zeros((0, 3))
    return pixels_to_points(idx, np.maximum(r, g).ravel()[idx], rgb.shape[1], rgb.shape[0])


def frame_view(state, rec, span: int) -> np.ndarray:
    """The accumulated BEV of a frame as the app serves it, decoded to (H, W, 3)."""
    from PIL import Image

    from klane.app.motion import accumulated_png

    png, _ = accumulated_png(state, rec, span)
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))


def score_seed(tmp: Path, seed: int, frames: int, span: int) -> list[dict]:
    from bench.bench_labelling import f1_of, lane_f1, make_sequence, range_counts, seen_lanes, truth_of
    from klane.app.state import AppState
    from klane.geometry import labels as L

    root, order, truth = make_sequence(tmp / f"seed-{seed}", frames, seed)
    state = AppState(root)
    rows = []
    for ts in order:
        seen = seen_lanes(view_points(frame_view(state, state.record(ts), span)))
        counts = range_counts(truth[ts], L.rasterize_polylines({k: np.asarray(v) for k, v in seen.items()}))
        t = truth_of(truth[ts])
        rows.append(
            {
                "ts": ts,
                "counts": counts,
                "near": f1_of([counts["near"]]),
                "far": f1_of([counts["far"]]),
                "lanes": {k: lane_f1(seen.get(k), k, t) for k in t.ids},
                "extra": sorted(set(seen) - set(t.ids)),
            }
        )
    return rows


def act_offline(lanes: dict, selected: int, actions: list[tuple]) -> dict[int, np.ndarray]:
    """The lanes on screen after ``actions`` as the editor applies them: a digit selects a lane, Shift + a digit
    swaps the selected lane with that one, Delete empties it, "," / "." move it a label cell left / right, a click
    adds a vertex to it (on one of its segments: puts one in there) and a drag moves its nearest vertex."""
    from bench.bench_labelling import CELL_Y_M

    lanes = {k: np.asarray(v, float) for k, v in lanes.items()}
    sel = selected
    for kind, what in actions:
        if kind == "click":
            point = np.asarray(what, float)
            seg = _on_segment(lanes[sel], point) if sel in lanes else -1
            if seg >= 0:
                lanes[sel] = np.insert(lanes[sel], seg + 1, point, axis=0)
            else:
                lanes[sel] = np.vstack([lanes[sel], point[None]]) if sel in lanes else point[None]
        elif kind == "drag":
            src, dst = (np.asarray(p, float) for p in what)
            if sel in lanes:
                lanes[sel][np.argmin(np.hypot(*(lanes[sel] - src).T))] = dst
        elif what.isdigit():
            sel = int(what)
        elif what.startswith("Shift+Digit"):
            other = int(what.removeprefix("Shift+Digit"))
            a, b = lanes.pop(sel, None), lanes.pop(other, None)
            lanes.update({k: v for k, v in ((other, a), (sel, b)) if v is not None})
            sel = other
        elif what == "Delete":
            lanes.pop(sel, None)
        elif what in (",", "."):
            lanes[sel] = lanes[sel] + [0.0, CELL_Y_M if what == "," else -CELL_Y_M]
    return lanes


def _on_segment(lane: np.ndarray, point: np.ndarray, tol_m: float = 0.05) -> int:
    """Index i of the lane's segment (i, i + 1) that ``point`` lies on, inside its middle 90 % as the editor
    takes it; -1 when none."""
    for i in range(len(lane) - 1):
        a, d = lane[i], lane[i + 1] - lane[i]
        length2 = float(d @ d)
        if length2 == 0:
            continue
        t = float((point - a) @ d) / length2
        if 0.05 < t < 0.95 and np.hypot(*(a + t * d - point)) < tol_m:
            return i
    return -1


def replay(folder: Path) -> list[dict]:
    """Per dumped frame: the actions the sighted plan takes now, and each lane's F1 before / seen / after."""
    from bench.bench_labelling import Truth, lane_f1, seen_lanes, sighted_plan

    rows = []
    for path in sorted(folder.glob("*.npz")):
        d = np.load(path, allow_pickle=False)
        pts, selected = d["pts"], int(d["selected"])
        lanes = {int(k): v for k, v in json.loads(str(d["lanes"])).items()}
        verts = {int(k): np.asarray(v) for k, v in json.loads(str(d["verts"])).items()}
        truth = Truth(d["grid"], verts, sorted(verts))
        seen = seen_lanes(pts)
        actions = sighted_plan(lanes, selected, seen, pts)[:-1]  # the save last
        after = act_offline(lanes, selected, actions)
        ids = sorted(set(truth.ids) | set(lanes) | set(after))
        rows.append(
            {
                "frame": path.stem,
                "actions": len(actions),
                "lanes": {
                    k: [
                        lane_f1(lanes.get(k), k, truth),
                        lane_f1(seen.get(k), k, truth),
                        lane_f1(after.get(k), k, truth),
                    ]
                    for k in ids
                },
            }
        )
    return rows


def _seeds(text: str, parser) -> list[int]:
    try:
        return [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        parser.error(f"--seeds {text}: expected comma-separated integers")


def _args():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="7,2,18", help="comma-separated seeds of bench_labelling's sequences")
    parser.add_argument("--frames", type=int, default=6)
    parser.add_argument("--span", type=int, default=3, help="frames each side in the accumulated BEV (1-10; b: 3)")
    parser.add_argument(
        "--replay", type=Path, help="a KLANE_SIGHTED_DUMP folder of the browser bench: replay its plans"
    )
    parser.add_argument("--json", type=Path, help="also write every figure to this file")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing --json file")
    args = parser.parse_args()
    args.seed_list = _seeds(args.seeds, parser)
    if not args.seed_list:
        parser.error("--seeds: expected at least one seed")
    if not 1 <= args.span <= 10:
        parser.error(f"--span {args.span}: expected 1 to 10 frames each side")
    if args.frames < 1:
        parser.error(f"--frames {args.frames}: expected at least 1")
    if args.replay is not None and (not args.replay.is_dir() or not any(args.replay.glob("*.npz"))):
        parser.error(f"--replay {args.replay}: expected a folder of the bench's .npz frames")
    if args.json is not None:  # checked before the work, not after
        if args.json.exists() and not args.overwrite:
            parser.error(f"--json {args.json}: the file exists (--overwrite replaces it)")
        if not args.json.parent.is_dir():
            parser.error(f"--json {args.json}: no folder {args.json.parent}")
    return args


def _replay_report(folder: Path) -> dict:
    rows = replay(folder)
    for row in rows:
        print(f"{row['frame']}: {row['actions']} actions")
        for k, (before, seen, after) in row["lanes"].items():
            print(f"  lane {k}: F1 before {before:.2f}, as seen {seen:.2f}, after {after:.2f}")
    print(f"actions a frame: {[r['actions'] for r in rows]}")
    return {"replay": rows}


def _seeds_report(args) -> dict:
    from bench.bench_labelling import f1_of

    figures = {}
    with tempfile.TemporaryDirectory() as tmp:
        for seed in args.seed_list:
            started = time.perf_counter()
            rows = score_seed(Path(tmp), seed, args.frames, args.span)
            for row in rows:
                lanes = ", ".join(f"{k}: {v:.2f}" for k, v in row["lanes"].items())
                extra = f"; seen, not in the truth: {row['extra']}" if row["extra"] else ""
                print(
                    f"seed {seed} frame {row['ts']}: conf F1 near {row['near']:.3f} far {row['far']:.3f}; "
                    f"lanes {lanes}{extra}"
                )
            near = f1_of([r["counts"]["near"] for r in rows])
            far = f1_of([r["counts"]["far"] for r in rows])
            print(f"seed {seed}: conf F1 near {near:.3f} far {far:.3f} ({time.perf_counter() - started:.0f} s)")
            figures[str(seed)] = {"near": near, "far": far, "frames": rows}
    return figures


def main() -> int:
    args = _args()
    figures = _replay_report(args.replay) if args.replay is not None else _seeds_report(args)
    if args.json:
        from klane.atomic import atomic_write_text

        atomic_write_text(args.json, json.dumps(figures, indent=1), overwrite=args.overwrite)
    return 0


if __name__ == "__main__":
    sys.exit(main())
