"""What the routers read from the tree, each file checked to resolve inside the data root and cached by its size
and mtime: the BEV picture, the point cloud, calibration, description lines, label versions."""

from __future__ import annotations

import io
import os
from pathlib import Path

import numpy as np

import klane.io
from klane import constants as C
from klane.app.palette import BEV_STYLES, recolour_bev
from klane.app.panel import png_bytes
from klane.app.safety import ABSENT, MAX_BYTES, AppError, check_inside, combined_version, file_version
from klane.app.state import AppState
from klane.geometry.bev import render_bev_image, render_bev_view_from_raster
from klane.io.files import read_regular
from klane.io.text import parse_description


def bad_file(exc: Exception) -> AppError:
    """A file of the tree that klane.io refused (its message names the file)."""
    return AppError(422, str(exc))


def _stat_key(path: Path) -> tuple:
    st = os.stat(path)
    return (str(path), st.st_size, st.st_mtime_ns)


def cloud(state: AppState, rec) -> np.ndarray:
    """The frame's point cloud (x, y, z, intensity as klane.io reads them), parsed once for the BEV view and the 3D
    points (one frame switch asks for both) and cached."""
    path = state.frame_file(rec, "pc")
    key = _stat_key(path)
    with state.parse_lock(key):
        pts = state.cloud_cache.get(key)
        if pts is None:
            try:
                pts = klane.io.read_pcd(path, fields=["x", "y", "z", "intensity"])
            except ValueError as exc:
                raise bad_file(exc) from None
            state.cloud_cache.put(key, pts)
    return pts


def bev_view(state: AppState, rec) -> np.ndarray:
    """The frame's labelling view (RGB, the published tool's look): drawn from the cloud when the frame has one
    (exact), else from its bev_image (a released raster: approximate, see
    klane.geometry.bev.render_bev_view_from_raster; an older klane RGB picture: as it is)."""
    if rec.has("pc"):
        return render_bev_image(cloud(state, rec))
    try:
        image, form = klane.io.read_bev_image(state.frame_file(rec, "bev_image"))
    except ValueError as exc:
        raise bad_file(exc) from None
    return render_bev_view_from_raster(image) if form == C.BEV_IMAGE_RELEASED else image


def bev_png(state: AppState, rec, style: str = "tool") -> bytes:
    """The frame's BEV as PNG in ``style`` (klane.app.palette.BEV_STYLES): the labelling tool's view or its grey
    levels; cached by the source file's size and mtime."""
    if style not in BEV_STYLES:
        raise AppError(400, f"style {style!r}; choose from {', '.join(BEV_STYLES)}")
    path = state.frame_file(rec, "pc" if rec.has("pc") else "bev_image")
    key = (*_stat_key(path), style)
    png = state.bev_cache.get(key)
    if png is None:
        rgb = bev_view(state, rec)
        png = png_bytes(recolour_bev(rgb) if style == "grey" else rgb)
    state.bev_cache.put(key, png)
    return png


def points(state: AppState, rec) -> np.ndarray:
    """(N, 4) little-endian float32 x, y, z (metres), intensity of the frame's returns (no-return points dropped)."""
    key = _stat_key(state.frame_file(rec, "pc"))
    arr = state.points_cache.get(key)
    if arr is None:
        pts = cloud(state, rec)
        cols = [np.asarray(pts[name], np.float32) for name in ("x", "y", "z", "intensity")]
        arr = np.stack(cols, axis=1)  # (N, 4)
        arr = arr[np.any(arr[:, :3] != 0, axis=1)]  # drop no-return points (x = y = z = 0)
        arr = np.ascontiguousarray(arr.astype("<f4"))
        state.points_cache.put(key, arr)
    return arr


def read_calib(state: AppState, seq: str) -> tuple[dict | None, str]:
    """The sequence's calibration values (None when calib_seq.txt is absent) and the file's version."""
    path = check_inside(state.root_real, state.calib_path(seq), state.root)
    version = file_version(path, MAX_BYTES["calib"])
    if version == ABSENT:
        return None, version
    try:
        calib = klane.io.read_calib(path)
    except ValueError as exc:
        raise bad_file(exc) from None
    return calib.as_dict(), version


EXTRINSICS = ("roll", "pitch", "yaw", "x", "y", "z")


def calib_is_nominal(calib: dict | None) -> bool:
    """Whether calibration values are a placeholder, not a calibration: the camera exactly at the lidar with no
    rotation, as ``klane import-bag`` writes without --calib (klane.geometry.camera.placeholder_calibration). No real
    camera sits there, so lanes projected with it miss the picture."""
    return calib is not None and all(calib[k] == 0.0 for k in EXTRINSICS)


def line_of(path: Path, ts: str) -> str | None:
    """The raw description line of ``ts`` (without newline), or None."""
    try:
        data = read_regular(path, MAX_BYTES["descriptions"])
    except FileNotFoundError:
        return None
    except ValueError as exc:
        raise bad_file(exc) from None
    for line in io.StringIO(data.decode("utf-8", errors="replace"), newline=""):
        if line.split(",", 1)[0].strip() == ts:  # the same matching rule as klane.io.update_test_description
            return line.rstrip("\r\n")
    return None


def label_version(paths: dict) -> str:
    """One version for a frame's label pickle and label image together."""
    return combined_version(
        file_version(paths["label"], MAX_BYTES["label"]),
        file_version(paths["bev_image_label"], MAX_BYTES["bev_image_label"]),
    )


def seq_description(state: AppState, seq: str) -> tuple[list[str], str | None]:
    """A sequence's description.txt words and the reason they could not be read (None when fine), cached by the
    file's size and mtime (filters read it per frame). A file that resolves outside the data root is not read."""
    if not seq:  # a test label without raw files has no sequence
        return [], None
    path = klane.io.sequence_paths(state.root, seq).description
    try:
        st = os.stat(path)
    except (FileNotFoundError, NotADirectoryError):
        return [], None
    key = ("description", seq, st.st_size, st.st_mtime_ns)
    hit = state.desc_cache.get(key)
    if hit is None:
        try:
            check_inside(state.root_real, path, state.root)
            words = list(state.index.description(seq))
            hit = (words, _unknown_words(words, state.rel(path)))
        except AppError as exc:
            hit = ([], exc.message)
        except (KeyError, FileNotFoundError, ValueError) as exc:
            hit = ([], str(exc))
        state.desc_cache.put(key, hit)
    return list(hit[0]), hit[1]


def _unknown_words(words: list[str], path) -> str | None:
    """The problem ``klane check`` reports for words outside the vocabulary (None when every word is known); the
    words are still shown, as text."""
    try:
        parse_description(",".join(words), path)
    except ValueError as exc:
        return str(exc)
    return None


def seq_words(state: AppState, seq: str) -> list[str]:
    """A sequence's description.txt words ([] when absent or unreadable)."""
    return seq_description(state, seq)[0]


def description_line(state: AppState, ts: str) -> str | None:
    """The frame's raw line of description_frames_test.txt (None when there is none); 403 when the file resolves
    outside the data root."""
    return line_of(check_inside(state.root_real, state.description_path(), state.root), ts)


def frame_summary(rec) -> dict:
    """A frame as the frame list shows it."""
    return {
        "ts": rec.ts,
        "seq": rec.seq,
        "split": rec.split,
        "conditions": list(rec.conditions),
        "num_lanes": rec.num_lanes,
        "files": sorted(k for k in rec.paths),
    }


def grid_info() -> dict:
    """The grid numbers the page draws with (klane.constants)."""
    return {
        "rows": C.GRID_ROWS,
        "cols": C.GRID_COLS,
        "label_cols": C.LABEL_COLS,
        "cell_x_m": C.CELL_X_M,
        "cell_y_m": C.CELL_Y_M,
        "image_rows": C.LABEL_IMAGE_ROWS,
        "image_cols": C.LABEL_IMAGE_COLS,
        "pixel_m": C.LABEL_IMAGE_PIXEL_M,
        "border_snap_px": C.BORDER_SNAP_PX,
        "roi_x": list(C.ROI_X),
        "roi_y": list(C.ROI_Y),
        "road_z_m": C.ROAD_Z_M,
        "num_lanes": C.NUM_LANES,
        "intensity_max": C.PROJ_INTENSITY_MAX,  # the lidar colour ramp's top (3D view, points on the camera)
    }
