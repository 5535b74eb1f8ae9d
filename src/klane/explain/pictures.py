"""Pictures of a captured Explanation (klane.explain.capture): the BEV input with label and prediction, block
heatmaps, the query patch's attention per block, and a RowRef network's lane-to-lane attention. RGB uint8 arrays;
matplotlib (Agg, no pyplot) lays out the figures with titles, colour bars and the lane legend. Heatmaps use
klane.vis.panels.HEAT_CMAP, which shares no hue with the lane colours. No torch.
"""

from __future__ import annotations

import numpy as np
from matplotlib.cm import ScalarMappable
from matplotlib.colors import Normalize
from matplotlib.figure import Figure

from klane import constants as C
from klane.geometry.bev import render_bev_image
from klane.vis.panels import HEAT_CMAP, NO_CLASS_COLOUR, lane_legend, prediction_picture, reading_bev, render_panels
from klane.vis.render import figure_rgb, overlay_grid

NUM_CHANNELS_SHOWN = 4  # channels per block in the heatmap figure
BEV_SCALE = 2  # BEV pictures at half the 1152 x 576 labelling resolution (8 cm pixels)


def bev_picture(points) -> np.ndarray:
    """(576, 288, 3) uint8 BEV of the cloud for reading (klane.vis.panels.reading_bev of the labelling view, halved,
    as the demo's pictures draw it), white when None."""
    if points is None:
        return np.full((C.LABEL_IMAGE_ROWS // BEV_SCALE, C.LABEL_IMAGE_COLS // BEV_SCALE, 3), 255, np.uint8)
    img = render_bev_image(points)  # (1152, 576, 3)
    h, w = img.shape[0] // BEV_SCALE, img.shape[1] // BEV_SCALE
    return reading_bev(img.reshape(h, BEV_SCALE, w, BEV_SCALE, 3).max(axis=(1, 3)))  # thin bright paint kept


def input_panels(
    bev_rgb: np.ndarray, label_grid: np.ndarray | None, conf: np.ndarray, cls: np.ndarray
) -> list[tuple[str, np.ndarray]]:
    """(title, picture) of BEV, BEV + label, BEV + prediction: the prediction drawn by the demo's rule
    (klane.vis.panels.prediction_picture: lane cells in lane colours, lane cells without a class in
    NO_CLASS_COLOUR), from ``conf`` (144, 144) probabilities and ``cls`` (144, 144) lane ids."""
    label = overlay_grid(bev_rgb, label_grid, 0.8) if label_grid is not None else bev_rgb
    return [("BEV input", bev_rgb), ("label", label), ("prediction", prediction_picture(bev_rgb, conf, cls))]


def render_input(bev_rgb: np.ndarray, label_grid: np.ndarray | None, conf: np.ndarray, cls: np.ndarray) -> np.ndarray:
    """BEV | BEV + label | BEV + prediction (:func:`input_panels`), side by side with titles and the lane legend:
    (H', W', 3) uint8."""
    return render_panels(
        input_panels(bev_rgb, label_grid, conf, cls), scale=1.0, legend_extra=[("lane cell, no class", NO_CLASS_COLOUR)]
    )


def render_features(exp, channels: int = NUM_CHANNELS_SHOWN) -> np.ndarray:
    """Heatmaps of the ``channels`` most varying channels of every block, one row per block, each with a colour bar
    of its activation values."""
    cells = []
    for name, feat in zip(exp.block_names, exp.features):
        order = np.argsort(-feat.reshape(len(feat), -1).std(axis=1))[:channels]
        cells.append([(feat[c], f"{name} ch {c}", None) for c in order])
    return _figure(cells, colourbar_label="activation")


def render_attention(exp, bev_rgb: np.ndarray, label_grid: np.ndarray | None) -> np.ndarray:
    """The query patch's head-averaged attention for every block over the BEV, labels and the query box, with a
    colour bar of the attention weights and the lane legend."""
    if not exp.query_maps:
        raise ValueError("no attention to draw: the model is not a GFC-T network or no query was given")
    cells = []
    base = overlay_grid(bev_rgb, label_grid) if label_grid is not None else bev_rgb
    lanes = (
        np.kron(
            np.asarray(label_grid) != C.BACKGROUND,
            np.ones((bev_rgb.shape[0] // exp.conf.shape[0], bev_rgb.shape[1] // exp.conf.shape[1]), bool),
        )
        if label_grid is not None
        else None
    )
    for name, amap in zip(exp.block_names, exp.query_maps):
        heat = _heat(amap, size=bev_rgb.shape[:2])
        # Opacity grows with the attention (sqrt: softmax maps are peaky), so unattended areas show the plain BEV.
        span = float(amap.max() - amap.min())
        weight = np.sqrt((amap - amap.min()) / span) if span > 0 else np.zeros_like(amap)
        alpha = (
            0.15
            + 0.75
            * np.kron(weight, np.ones((bev_rgb.shape[0] // amap.shape[0], bev_rgb.shape[1] // amap.shape[1])))[
                ..., None
            ]
        )
        mixed = ((1 - alpha) * base + alpha * heat).astype(np.uint8)
        if lanes is not None:  # keep the lane colours crisp on top
            mixed[lanes] = base[lanes]
        title = f"{name}: query ({exp.query[0]}, {exp.query[1]})"
        cells.append(
            (
                _draw_box(mixed, exp.query, exp.patch_size, exp.conf.shape[0]),
                title,
                Normalize(float(amap.min()), float(amap.max())),
            )
        )
    return _figure(
        [cells], colourbar_label="attention (heads averaged)", legend=lane_legend([("query patch", (255, 255, 255))])
    )


def render_lane_attention(exp) -> np.ndarray:
    """A RowRef network's lane-correlation attention: one K x K matrix per block (heads averaged), row = the lane
    token attending, column = the lane attended to, values printed in the cells. Lanes stage 1 did not find are
    greyed out and marked "absent" (they are no tokens of the block)."""
    if not exp.lane_attention:
        raise ValueError("no lane attention to draw: the model has no row-wise lane correlation head")
    k = exp.lane_attention[0].shape[-1]
    exists = np.ones(k, bool) if exp.lane_exists is None else np.asarray(exp.lane_exists, bool)
    ticks = [f"{i}" if exists[i] else f"{i}\nabsent" for i in range(k)]
    n = len(exp.lane_attention)
    fig = Figure(figsize=(3.6 * n, 3.8))
    axes = fig.subplots(1, n, squeeze=False)[0]
    for j, (ax, attn) in enumerate(zip(axes, exp.lane_attention)):
        mean = np.asarray(attn, np.float64).mean(0)  # (K, K)
        both = exists[:, None] & exists[None, :]
        top = float(mean[both].max()) if both.any() else 1.0
        cmap = HEAT_CMAP.with_extremes(bad=(0.82, 0.82, 0.82))
        ax.imshow(np.ma.masked_array(mean, mask=~both), cmap=cmap, vmin=0.0, vmax=top, interpolation="nearest")
        for r in range(k):
            for c in range(k):
                if exists[r] and exists[c]:
                    ax.text(
                        c,
                        r,
                        f"{mean[r, c]:.2f}",
                        ha="center",
                        va="center",
                        fontsize=7,
                        color="white" if mean[r, c] < 0.45 * top else "black",
                    )
        ax.set_xticks(range(k), ticks, fontsize=7)
        ax.set_yticks(range(k), ticks, fontsize=7)
        ax.set_xlabel("attended lane", fontsize=8)
        ax.set_ylabel("attending lane", fontsize=8)
        ax.set_title(f"lane correlation block {j + 1} (heads averaged)", fontsize=8)
    fig.tight_layout()
    return figure_rgb(fig)


def _heat(values: np.ndarray, size: tuple[int, int] | None = None) -> np.ndarray:
    """Values (h, w) -> HEAT_CMAP colours (H, W, 3) uint8, min-max normalised, nearest-upsampled to ``size``."""
    v = np.asarray(values, np.float64)
    span = v.max() - v.min()
    v = (v - v.min()) / span if span > 0 else np.zeros_like(v)
    rgb = (HEAT_CMAP(v)[..., :3] * 255).astype(np.uint8)
    if size is not None:
        rgb = np.kron(rgb, np.ones((size[0] // v.shape[0], size[1] // v.shape[1], 1), np.uint8))
    return rgb


def _draw_box(img: np.ndarray, query: tuple[int, int], patch: int, grid_size: int) -> np.ndarray:
    """White rectangle around the query's patch (label orientation) on a BEV picture."""
    out = img.copy()
    ry, rx = img.shape[0] // grid_size, img.shape[1] // grid_size
    # The patch in label orientation: patches tile the flipped grid, which is aligned because G % p == 0.
    r0, c0 = (query[0] // patch) * patch, (query[1] // patch) * patch
    top, left, bottom, right = r0 * ry, c0 * rx, (r0 + patch) * ry - 1, (c0 + patch) * rx - 1
    for t in range(2):
        out[top + t, left : right + 1] = out[bottom - t, left : right + 1] = 255
        out[top : bottom + 1, left + t] = out[top : bottom + 1, right - t] = 255
    return out


def _figure(rows: list[list[tuple]], colourbar_label: str, legend: list | None = None) -> np.ndarray:
    """Lay panels out on a grid, each titled with its own colour bar; return the figure as (H, W, 3) uint8.

    Each cell is (picture, title, norm): an RGB picture with the ``Normalize`` its colours were made with, or a
    (h, w) array of values drawn with HEAT_CMAP (norm None: its own min..max)."""
    n_rows, n_cols = len(rows), max(len(r) for r in rows)
    h, w = rows[0][0][0].shape[:2]
    panel_w = 3.0 if n_cols > 1 else 4.5  # inches; a lone panel (one-block network) gets more room
    ncol = min(len(legend), 4 * n_cols) if legend else 1
    legend_in = 0.15 + 0.22 * -(-len(legend) // ncol) if legend else 0.0  # one line per ncol entries
    fig = Figure(figsize=(panel_w * n_cols * 1.18, panel_w * h / w * n_rows + 0.4 * n_rows + legend_in))
    axes = fig.subplots(n_rows, n_cols, squeeze=False)
    for i in range(n_rows):
        for j in range(n_cols):
            ax = axes[i][j]
            ax.axis("off")
            if j >= len(rows[i]):
                continue
            picture, title, norm = rows[i][j]
            if picture.ndim == 2:
                image = ax.imshow(picture, cmap=HEAT_CMAP, interpolation="nearest")
            else:
                ax.imshow(picture, interpolation="nearest")
                image = ScalarMappable(norm=norm, cmap=HEAT_CMAP)
            bar = fig.colorbar(image, ax=ax, fraction=0.046, pad=0.02)
            bar.ax.tick_params(labelsize=6)
            bar.set_label(colourbar_label, fontsize=7)
            ax.set_title(title, fontsize=8)
    fig.tight_layout(rect=(0.0, legend_in / fig.get_figheight(), 1.0, 1.0))
    if legend:
        fig.legend(handles=legend, loc="lower center", ncol=ncol, fontsize=7, frameon=False)
    return figure_rgb(fig)
