"""The Explain panel: klane.explain.frame.explain_frame pictures for one frame and a query cell, as base64 PNGs."""

from __future__ import annotations

import base64
import dataclasses

import numpy as np

from klane.app.safety import AppError
from klane.app.state import AppState
from klane.vis import png_bytes as _png_bytes

TITLES = {
    "input": "BEV input | label | prediction",
    "features": "block feature heatmaps",
    "attention": "attention of the query patch, per block (head average)",
    "lane_attention": "lane-to-lane attention of the lane-correlation block (RowRef)",
}


def png_bytes(rgb: np.ndarray) -> bytes:
    """PNG of an (H, W, 3) uint8 picture, fast compression (served at once)."""
    return _png_bytes(np.asarray(rgb, np.uint8), compress_level=1)


def explain_available(state: AppState) -> bool:
    return getattr(state.predictor, "model", None) is not None


def explain(state: AppState, rec, query) -> dict:
    if not explain_available(state):
        raise AppError(404, "Explain needs a network checkpoint (start the app with --ckpt CKPT)")
    from klane.explain.frame import explain_frame  # torch: only with a network loaded

    pred = state.predictor
    try:
        figures = explain_frame(pred.model, state.index, rec.ts, query=query)
    except (ValueError, FileNotFoundError) as exc:
        raise AppError(422, f"frame {rec.ts}: explain failed: {exc}") from None
    images = []
    for key, rgb in figure_items(figures):
        title = TITLES.get(key, key)
        images.append(
            {
                "title": title,
                "png": base64.b64encode(png_bytes(rgb)).decode("ascii"),
                "shape": list(np.asarray(rgb).shape),
            }
        )
    return {"ts": rec.ts, "query": list(query) if query else None, "images": images}


def figure_items(figures) -> list[tuple[str, np.ndarray]]:
    """Accept a mapping title -> RGB array, a list of (title, RGB) or a dataclass with such fields."""
    if dataclasses.is_dataclass(figures):
        figures = {f.name: getattr(figures, f.name) for f in dataclasses.fields(figures)}
    items = figures.items() if hasattr(figures, "items") else figures
    out = []
    for title, rgb in items:
        arr = np.asarray(rgb)
        if arr.ndim == 3 and arr.shape[2] in (3, 4) and arr.dtype == np.uint8:
            out.append((str(title), arr[..., :3]))
    return out
