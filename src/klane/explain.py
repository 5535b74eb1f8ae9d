"""Looking inside a lane network: block feature maps and GFC-T attention, captured with forward hooks only.

``capture(model, batch, query)`` runs the model once with forward hooks on the backbone's blocks (GFC) or stages
(RNF) and on every GFC-T block's ``attn.attend`` softmax (docs/interfaces.md, "Hooks the explain tools rely on").
The hooks only copy tensors, so the model's outputs are exactly those of a plain forward. Everything returned is
in label orientation (row 0 farthest ahead, col 0 leftmost), like the network outputs.

``explain_frame(model, index, ts, query)`` does it for one frame of a tree and renders RGB pictures: the BEV input
with label and prediction, heatmaps of a few channels per block, and (GFC-T) the query patch's attention for every
block over the BEV with the labels and the query box. ``klane explain`` writes them as PNGs; the app shows them.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from klane import constants as C

log = logging.getLogger(__name__)

NUM_CHANNELS_SHOWN = 4  # channels per block in the heatmap figure
_SCALE = 2  # BEV pictures at half the 1152 x 576 labelling resolution (8 cm pixels)


@dataclass
class Explanation:
    """What ``capture`` saw, first item of the batch, label orientation.

    Attributes:
        conf: (G, G) float32 confidence (probability) of the forward pass.
        cls_logits: (7, G, G) float32 class logits.
        block_names: one name per captured block ("block 1", ...) or RNF stage ("stage 1", ...).
        features: per block, (C_i, G, G) float32 feature maps (GFC tokens unflattened by the network's own
            ``tokens_to_map``; RNF stages upsampled bilinearly to G x G).
        attention: per GFC-T block, (heads, L, L) float32 softmax probabilities (rows sum to one); tokens in the
            network's order (row-major over the patch grid in projection orientation). Empty for other backbones.
        query: the query cell (row, col) in label cells, or None.
        query_token: index of the query's patch among the L tokens, or None.
        query_maps: per GFC-T block, (G, G) float32 head-averaged attention of the query patch over all patches,
            each patch's value spread over its p x p cells (label orientation). Empty without attention or query.
        patch_size: GFC patch side in cells (None for RNF).
    """

    conf: np.ndarray
    cls_logits: np.ndarray
    block_names: list[str] = field(default_factory=list)
    features: list[np.ndarray] = field(default_factory=list)
    attention: list[np.ndarray] = field(default_factory=list)
    query: tuple[int, int] | None = None
    query_token: int | None = None
    query_maps: list[np.ndarray] = field(default_factory=list)
    patch_size: int | None = None


def query_token(query: tuple[int, int], grid_size: int, patch_size: int) -> int:
    """Token index of the patch holding label cell ``query`` = (row, col): the network sees the flipped map."""
    row, col = query
    if not (0 <= row < grid_size and 0 <= col < grid_size):
        raise ValueError(f"query cell ({row}, {col}) is outside the {grid_size} x {grid_size} label grid")
    prow, pcol = grid_size - 1 - row, grid_size - 1 - col  # projection orientation
    return (prow // patch_size) * (grid_size // patch_size) + pcol // patch_size


def attention_to_map(row: np.ndarray, grid_size: int, patch_size: int) -> np.ndarray:
    """(L,) attention over tokens -> (G, G) label-orientation map, each patch's value on its p x p cells."""
    n = grid_size // patch_size
    patches = np.asarray(row, dtype=np.float32).reshape(n, n)[::-1, ::-1]  # projection -> label orientation
    return np.kron(patches, np.ones((patch_size, patch_size), dtype=np.float32))  # (G, G)


def capture(model, batch: dict, query: tuple[int, int] | None = None) -> Explanation:
    """Run ``model(batch)`` once, recording block outputs and GFC-T attention through forward hooks.

    Args:
        model: a klane LaneNet (any backbone; GFC ones expose ``blocks``/``tokens_to_map``, RNF ``stages``).
        batch: the model's input dict of tensors (see klane.models.LaneNet); only the first item is kept.
        query: label cell (row, col) whose patch's attention is summarised in ``query_maps`` (GFC-T).

    Returns:
        Explanation (numpy, first batch item). The forward is run under torch.no_grad(); the caller picks
        train or eval mode.
    """
    import torch
    import torch.nn.functional as F

    backbone = model.backbone
    grid_size = int(getattr(model, "grid_size", C.GRID_ROWS))
    blocks = getattr(backbone, "blocks", None)
    stages = getattr(backbone, "stages", None)
    raw: dict[str, list] = {"blocks": [], "attn": []}
    handles = []

    def keep(store: str):
        def hook(_module, _inputs, output):
            raw[store].append(output[:1].detach().clone())  # a copy; returning None leaves the output untouched

        return hook

    try:
        if blocks is not None and hasattr(backbone, "tokens_to_map"):
            handles += [b.register_forward_hook(keep("blocks")) for b in blocks]
            handles += [b.attn.attend.register_forward_hook(keep("attn")) for b in blocks if hasattr(b, "attn")]
            names = [f"block {i + 1}" for i in range(len(blocks))]
        elif stages is not None:
            handles += [s.register_forward_hook(keep("blocks")) for s in stages]
            names = [f"stage {i + 1}" for i in range(len(stages))]
        else:
            handles.append(backbone.register_forward_hook(keep("blocks")))
            names = ["backbone"]
        with torch.no_grad():
            out = model(batch)
    finally:
        for h in handles:
            h.remove()

    features = []
    with torch.no_grad():
        for t in raw["blocks"]:
            if t.dim() == 3:  # GFC tokens (1, L, N_h) -> the network's own unflatten
                t = backbone.tokens_to_map(t)
            if t.shape[-2:] != (grid_size, grid_size):
                t = F.interpolate(t, size=(grid_size, grid_size), mode="bilinear", align_corners=False)
            features.append(t[0].flip(-2, -1).float().cpu().numpy())  # (C, G, G) label orientation
    attention = [a[0].float().cpu().numpy() for a in raw["attn"]]  # (heads, L, L)
    exp = Explanation(
        conf=out["conf"][0].float().cpu().numpy(),
        cls_logits=out["cls_logits"][0].float().cpu().numpy(),
        block_names=names,
        features=features,
        attention=attention,
        patch_size=getattr(backbone, "patch_size", None),
    )
    if query is not None and attention and exp.patch_size:
        exp.query = (int(query[0]), int(query[1]))
        exp.query_token = query_token(exp.query, grid_size, exp.patch_size)
        exp.query_maps = [attention_to_map(a[:, exp.query_token].mean(0), grid_size, exp.patch_size) for a in attention]
    return exp


def default_query(label_grid: np.ndarray, points=None, min_x_m: float = 10.0) -> tuple[int, int]:
    """A query cell: on an occluded lane when there is one, else the centre of the ego lane.

    A labelled cell counts as occluded when no lidar return lies within 2 cells of it and something above the road
    (a return more than 0.3 m over the ground band, e.g. a vehicle) lies nearer in the same direction (within
    half a degree of azimuth): a shadow, not one of the gaps between far rings. Cells nearer than ``min_x_m`` are
    ignored. Among the occluded cells the lane with the most of them wins and its middle cell is returned.

    Args:
        label_grid: (144, 144) lane ids / 255, label orientation.
        points: the frame's cloud with x, y, z (anything klane.bev.as_columns takes), or None.
        min_x_m: nearest x considered for occlusion.
    """
    grid = np.asarray(label_grid)
    if points is not None:
        occluded = occluded_cells(grid, points, min_x_m)
        if occluded.any():
            lane = int(np.bincount(grid[occluded], minlength=C.NUM_LANES).argmax())
            r, c = np.nonzero(occluded & (grid == lane))
            k = np.argsort(r)[len(r) // 2]
            return int(r[k]), int(c[k])
    mid = grid.shape[0] // 2
    left, right = np.nonzero(grid[mid] == 2)[0], np.nonzero(grid[mid] == 3)[0]
    if len(left) and len(right):
        return mid, (int(left[0]) + int(right[0])) // 2
    return mid, grid.shape[1] // 2


_OBSTACLE_Z_M = -1.2  # above the ground band (road near z = -1.5)
_AZIMUTH_BIN_DEG = 0.25


def occluded_cells(label_grid: np.ndarray, points, min_x_m: float = 10.0) -> np.ndarray:
    """(144, 144) bool: labelled cells in a lidar shadow (see ``default_query``)."""
    from scipy.ndimage import maximum_filter

    from klane import bev, labels

    cols = bev.as_columns(points, fields=("x", "y", "z"))
    x, y, z = cols["x"], cols["y"], cols["z"]
    seen = maximum_filter(_occupancy(x, y), size=5, mode="constant") > 0
    rows, colz = np.nonzero((label_grid != C.BACKGROUND) & ~seen)
    cx, cy = labels.cell_center_xy(rows, colz)
    keep = cx >= min_x_m
    rows, colz, cx, cy = rows[keep], colz[keep], cx[keep], cy[keep]
    out = np.zeros(label_grid.shape, bool)
    obstacle = (z > _OBSTACLE_Z_M) & (x > 0.5)
    if not len(rows) or not obstacle.any():
        return out
    n_bins = int(180 / _AZIMUTH_BIN_DEG)
    nearest = np.full(n_bins + 2, np.inf)  # padded by one bin each side

    def bins(xs, ys):
        return np.clip(((np.degrees(np.arctan2(ys, xs)) + 90.0) / _AZIMUTH_BIN_DEG).astype(int), 0, n_bins - 1) + 1

    np.minimum.at(nearest, bins(x[obstacle], y[obstacle]), np.hypot(x[obstacle], y[obstacle]))
    b = bins(cx, cy)
    blocker = np.minimum(np.minimum(nearest[b - 1], nearest[b]), nearest[b + 1])
    shadow = blocker < np.hypot(cx, cy) - 0.5
    out[rows[shadow], colz[shadow]] = True
    return out


def _occupancy(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """(144, 144) uint8: 1 on label cells holding at least one return of the ROI."""
    from klane import labels

    keep = (x > C.PROJ_X_MIN_M) & (x < C.ROI_X[1]) & (y > C.ROI_Y[0]) & (y < C.ROI_Y[1])
    r, c = labels.xy_to_cell(x[keep], y[keep])
    r, c = np.asarray(r), np.asarray(c)
    inside = (r >= 0) & (r < C.GRID_ROWS) & (c >= 0) & (c < C.GRID_COLS)
    occ = np.zeros((C.GRID_ROWS, C.GRID_COLS), np.uint8)
    occ[r[inside], c[inside]] = 1
    return occ


# ---------------------------------------------------------------------------------------------------------------
# Rendering (RGB uint8 arrays; matplotlib Agg only for the figure layouts with titles)


def overlay_lanes(bev_rgb: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """BEV picture (H, W, 3) in label orientation with the lane cells of ``grid`` (144 x 144) painted in colour."""
    h, w = bev_rgb.shape[:2]
    ry, rx = h // grid.shape[0], w // grid.shape[1]
    out = bev_rgb.copy()
    big = np.kron(np.asarray(grid, np.int32), np.ones((ry, rx), np.int32))  # (H, W)
    for lane, colour in enumerate(C.LANE_COLOURS):
        out[big == lane] = colour
    return out


def _bev_picture(points) -> np.ndarray:
    """(576, 288, 3) uint8 BEV of the cloud (klane.bev.render_bev_image, halved), black when there is none."""
    if points is None:
        return np.zeros((C.LABEL_IMAGE_ROWS // _SCALE, C.LABEL_IMAGE_COLS // _SCALE, 3), np.uint8)
    from klane import bev

    img = bev.render_bev_image(points)  # (1152, 576, 3)
    h, w = img.shape[0] // _SCALE, img.shape[1] // _SCALE
    return img.reshape(h, _SCALE, w, _SCALE, 3).max(axis=(1, 3))  # keep thin bright paint visible


def _pred_grid(exp: Explanation) -> np.ndarray:
    """The benchmark's conf_cls_idx map: argmax class where conf > 0.5, else 255."""
    cls = exp.cls_logits.argmax(0).astype(np.uint8)
    cls[cls == C.NUM_CLASSES - 1] = C.BACKGROUND
    cls[exp.conf <= 0.5] = C.BACKGROUND
    return cls


def render_input(bev_rgb: np.ndarray, label_grid: np.ndarray | None, pred_grid: np.ndarray) -> np.ndarray:
    """BEV | BEV + label | BEV + prediction, side by side with titles: (H', W', 3) uint8."""
    panels = [("BEV input", bev_rgb), ("label", overlay_lanes(bev_rgb, label_grid) if label_grid is not None
              else bev_rgb), ("prediction", overlay_lanes(bev_rgb, pred_grid))]  # fmt: skip
    return _figure([[p] for _, p in panels], [[t] for t, _ in panels], transpose=True)


def render_features(exp: Explanation, channels: int = NUM_CHANNELS_SHOWN) -> np.ndarray:
    """Heatmaps of the ``channels`` most varying channels of every block: one row per block."""
    rows, titles = [], []
    for name, feat in zip(exp.block_names, exp.features):
        order = np.argsort(-feat.reshape(len(feat), -1).std(axis=1))[:channels]
        rows.append([_heat(feat[c]) for c in order])
        titles.append([f"{name} ch {c}" for c in order])
    return _figure(rows, titles)


def render_attention(exp: Explanation, bev_rgb: np.ndarray, label_grid: np.ndarray | None) -> np.ndarray:
    """The query patch's head-averaged attention for every block over the BEV, labels and the query box."""
    if not exp.query_maps:
        raise ValueError("no attention to draw: the model is not a GFC-T network or no query was given")
    panels, titles = [], []
    base = overlay_lanes(bev_rgb, label_grid) if label_grid is not None else bev_rgb
    lanes = np.kron(np.asarray(label_grid) != C.BACKGROUND, np.ones((bev_rgb.shape[0] // exp.conf.shape[0],
                    bev_rgb.shape[1] // exp.conf.shape[1]), bool)) if label_grid is not None else None  # fmt: skip
    for name, amap in zip(exp.block_names, exp.query_maps):
        heat = _heat(amap, size=bev_rgb.shape[:2])
        # Opacity grows with the attention (sqrt: softmax maps are peaky), so unattended areas show the plain BEV.
        span = float(amap.max() - amap.min())
        weight = np.sqrt((amap - amap.min()) / span) if span > 0 else np.zeros_like(amap)
        alpha = 0.15 + 0.75 * np.kron(weight, np.ones((bev_rgb.shape[0] // amap.shape[0],
                                                       bev_rgb.shape[1] // amap.shape[1])))[..., None]  # fmt: skip
        mixed = ((1 - alpha) * base + alpha * heat).astype(np.uint8)
        if lanes is not None:  # keep the lane colours crisp on top
            mixed[lanes] = base[lanes]
        panels.append(_draw_box(mixed, exp.query, exp.patch_size, exp.conf.shape[0]))
        titles.append(f"{name}: query ({exp.query[0]}, {exp.query[1]})")
    return _figure([panels], [titles])


def write_png(path, rgb: np.ndarray, overwrite: bool = True):
    """Write an (H, W, 3) uint8 picture as PNG atomically; returns the Path."""
    import io

    from PIL import Image

    from klane.io.atomic import atomic_write_bytes

    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(rgb, dtype=np.uint8)).save(buf, format="PNG")
    return atomic_write_bytes(path, buf.getvalue(), overwrite=overwrite)


def _heat(values: np.ndarray, size: tuple[int, int] | None = None) -> np.ndarray:
    """Values (h, w) -> jet colours (H, W, 3) uint8, min-max normalised, nearest-upsampled to ``size``."""
    import matplotlib

    v = np.asarray(values, np.float64)
    span = v.max() - v.min()
    v = (v - v.min()) / span if span > 0 else np.zeros_like(v)
    rgb = (matplotlib.colormaps["jet"](v)[..., :3] * 255).astype(np.uint8)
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


def _figure(rows: list[list[np.ndarray]], titles: list[list[str]], transpose: bool = False) -> np.ndarray:
    """Lay pictures out on a grid with titles; return the figure as (H, W, 3) uint8."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if transpose:
        rows = [list(r) for r in zip(*rows)]
        titles = [list(t) for t in zip(*titles)]
    n_rows, n_cols = len(rows), max(len(r) for r in rows)
    h, w = rows[0][0].shape[:2]
    panel_w = 3.0 if n_cols > 1 else 4.5  # inches; a lone panel (one-block network) gets more room
    fig, axes = plt.subplots(n_rows, n_cols, figsize=(panel_w * n_cols, panel_w * h / w * n_rows + 0.4 * n_rows),
                             squeeze=False)  # fmt: skip
    for i in range(n_rows):
        for j in range(n_cols):
            ax = axes[i][j]
            ax.axis("off")
            if j < len(rows[i]):
                ax.imshow(rows[i][j], interpolation="nearest")
                ax.set_title(titles[i][j], fontsize=8)
    fig.tight_layout()
    fig.canvas.draw()
    rgb = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    plt.close(fig)
    return rgb


# ---------------------------------------------------------------------------------------------------------------
# One frame of a tree


def frame_batch(model, record) -> dict:
    """The model's input batch (batch of one) for a FrameRecord (klane.data.dataset.load_inputs)."""
    import torch

    from klane.data.dataset import load_inputs

    arrays = load_inputs(record, model.input_kind)
    device = next(model.parameters()).device
    return {k: torch.from_numpy(np.ascontiguousarray(v))[None].to(device) for k, v in arrays.items()}


def explain_frame(model, index, ts: str, query: tuple[int, int] | None = None) -> dict[str, np.ndarray]:
    """Pictures that explain the model on frame ``ts`` of a klane.io.DatasetIndex.

    Args:
        model: a klane LaneNet (put in eval mode here).
        index: the tree's DatasetIndex.
        ts: the frame's time string.
        query: label cell (row, col) for the attention maps; default ``default_query`` (occluded lane or ego lane).

    Returns:
        {"input": BEV | label | prediction, "features": block heatmaps, "attention": query attention per block
        (GFC-T networks only)}, each an (H, W, 3) uint8 RGB array.
    """
    from klane import io as kio
    from klane import labels

    record = index.frame(ts)
    points = kio.read_pcd(record.paths["pc"]) if record.has("pc") else None
    label_grid = labels.grid_of(kio.read_label(record.paths["label"])) if record.has("label") else None
    if query is None:
        if label_grid is not None:
            query = default_query(label_grid, points)
        else:
            query = (C.GRID_ROWS // 2, C.GRID_COLS // 2)
    model.eval()
    exp = capture(model, frame_batch(model, record), query=query)
    bev_rgb = _bev_picture(points)
    images = {"input": render_input(bev_rgb, label_grid, _pred_grid(exp)), "features": render_features(exp)}
    if exp.query_maps:
        images["attention"] = render_attention(exp, bev_rgb, label_grid)
    log.debug("explain %s: query %s, %d blocks", ts, query, len(exp.features))
    return images
