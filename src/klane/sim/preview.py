"""A picture of one simulated frame: BEV labelling view with the label lines, and the camera image."""

from __future__ import annotations

import numpy as np
from PIL import Image

from klane.constants import LANE_COLOURS
from klane.sim.camera import IMAGE_H, IMAGE_W


def preview_image(result, width: int = 1600) -> np.ndarray:
    """(H, W, 3) uint8: the labelling tool's BEV view, the same with the label lines, and the camera image."""
    from scipy.ndimage import maximum_filter

    from klane.geometry.bev import render_bev_image
    from klane.geometry.labels import render_label_image

    bev = render_bev_image(result.points)  # (1152, 576, 3)
    bev = maximum_filter(bev, size=(3, 3, 1))  # thicker points so that they survive the downscale
    # Brighten the sparse points a little so that they survive downscaling.
    lab = render_label_image(result.truth.polylines)[..., ::-1]  # the tool's lane colours, BGR -> RGB
    lines = lab.any(axis=2)
    over = bev.copy()
    # Lane lines drawn dimly under the points (3 px wide) so the returns stay visible.
    wide = lines | np.roll(lines, 1, axis=1) | np.roll(lines, -1, axis=1)
    lab_w = np.maximum(np.maximum(lab, np.roll(lab, 1, axis=1)), np.roll(lab, -1, axis=1))
    empty = ~bev.any(axis=2)
    over[wide & empty] = (lab_w[wide & empty] * 0.45).astype(np.uint8)
    side = np.concatenate([bev, np.full((1152, 8, 3), 255, np.uint8), over], axis=1)  # (1152, 1160, 3)
    panels = [side]
    if result.camera is not None:
        cam = np.asarray(Image.fromarray(result.camera).resize((int(IMAGE_W * 1152 / IMAGE_H), 1152)))
        panels += [np.full((1152, 8, 3), 255, np.uint8), cam]
    img = np.concatenate(panels, axis=1)
    h = int(img.shape[0] * width / img.shape[1])
    return np.asarray(Image.fromarray(img).resize((width, h), Image.LANCZOS))


def legend_colours() -> tuple:
    return LANE_COLOURS


def main(argv: list[str] | None = None) -> int:
    """python -m klane.sim.preview OUT.png [--seed S] [--frames N] [--pick seq:frame ...]: rows of frames."""
    import argparse

    from klane.sim import SENSORS, build_world, plan_dataset, simulate_frame, world_rng

    ap = argparse.ArgumentParser(description=main.__doc__)
    ap.add_argument("out")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--pick", nargs="+", default=["6:2", "8:4"], help="sequence number:frame index")
    args = ap.parse_args(argv)
    plans = {p.spec.index: p for p in plan_dataset(args.frames, args.seed, "klane")}
    rows = []
    for item in args.pick:
        seq, frame = (int(v) for v in item.split(":"))
        plan = plans[seq]
        world = build_world(world_rng(args.seed, seq), plan.spec)
        res = simulate_frame(world, plan, frame, args.seed, SENSORS["os2-64"], camera=True)
        rows.append(preview_image(res))
    Image.fromarray(np.concatenate(rows, axis=0)).save(args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
