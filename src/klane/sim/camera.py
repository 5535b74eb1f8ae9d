"""Front camera: per-pixel ray casting of the same scene at reduced resolution, shaded, upscaled, JPEG.

The calibration follows docs/format.md: p_cam = R p_lidar + t, R = Rz(yaw) Ry(pitch) Rx(roll) in degrees,
u = px - fx * y_c / x_c, v = py - fy * z_c / x_c (the camera frame keeps the lidar's axes, x forward).
"""

from __future__ import annotations

import io

import numpy as np
from PIL import Image, ImageFilter

from klane.constants import CAMERA_SIZE
from klane.geometry.camera import rotation_from_rpy as rotation
from klane.io import Calibration
from klane.sim import materials as M
from klane.sim import raycast as R
from klane.sim.lidar import _value_noise, surface_materials
from klane.sim.scene import BOX_SIGN, FrameScene

IMAGE_W, IMAGE_H = CAMERA_SIZE
RENDER_SCALE = 3  # ray cast one pixel in 3 x 3, then upscale
JPEG_QUALITY = 88


def draw_calibration(rng: np.random.Generator) -> Calibration:
    """A windshield camera about 0.5 m ahead of and 0.3 m below the roof lidar, looking slightly down."""
    f = rng.uniform(1150.0, 1300.0)
    cam_pos = np.array([rng.uniform(0.3, 0.7), rng.uniform(-0.1, 0.1), rng.uniform(-0.35, -0.25)])
    roll, pitch, yaw = rng.normal(0, 0.3), -rng.uniform(1.0, 3.0), rng.normal(0, 0.5)
    rot = rotation(roll, pitch, yaw)
    t = -rot @ cam_pos
    return Calibration(
        fx=round(f, 3),
        fy=round(f * rng.uniform(0.998, 1.002), 3),
        px=round(960 + rng.normal(0, 8), 3),
        py=round(600 + rng.normal(0, 8), 3),
        roll=round(roll, 4),
        pitch=round(pitch, 4),
        yaw=round(yaw, 4),
        x=round(float(t[0]), 4),
        y=round(float(t[1]), 4),
        z=round(float(t[2]), 4),
    )


def camera_rays(calib: Calibration, scale: int = RENDER_SCALE) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
    """Camera centre (3,) and unit pixel rays (H*W, 3) in the lidar frame, at 1/scale resolution."""
    w, h = IMAGE_W // scale, IMAGE_H // scale
    u = (np.arange(w) + 0.5) * scale
    v = (np.arange(h) + 0.5) * scale
    uu, vv = np.meshgrid(u, v)
    d_cam = np.stack([np.ones_like(uu), -(uu - calib.px) / calib.fx, -(vv - calib.py) / calib.fy], axis=-1)
    rot = rotation(calib.roll, calib.pitch, calib.yaw)
    d = d_cam.reshape(-1, 3) @ rot  # R^T d_cam, row vectors
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    centre = -rot.T @ np.array([calib.x, calib.y, calib.z])
    return centre, d, (h, w)


def _hash_noise(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Deterministic pseudo-random values in [0, 1) from two integer grids (texture)."""
    h = (a.astype(np.int64) * 73856093) ^ (b.astype(np.int64) * 19349663)
    h = (h ^ (h >> 13)) * 1274126177
    return ((h ^ (h >> 16)) & 0xFFFF) / 65536.0


def render_camera(
    scene: FrameScene, calib: Calibration, night: bool, rng: np.random.Generator, scale: int = RENDER_SCALE
) -> np.ndarray:
    """The front image (1200, 1920, 3) uint8.

    1. Cast the camera's rays; 2. surface colours (materials, worn and yellow paint, vehicle bodies) and
    3. textures (asphalt grain and patches, facade windows); 4. sun or headlight and street lamp lighting;
    5. emissive lights; 6. fog and sky; 7. bloom at night; 8. exposure, vignetting, resize and sensor noise.
    """
    centre_s, dirs_s, (h, w) = camera_rays(calib, scale)
    level = scene.sensor_from_level.T
    origin = level @ centre_s
    dirs = dirs_s @ level.T
    hits = R.cast(scene, origin, dirs, max_range_m=400.0)
    mat, wear, yellow, _ = surface_materials(scene, hits, origin, dirs)
    hit = hits.kind != R.NONE
    p = origin + np.where(hit, hits.t, 0.0)[:, None] * dirs
    colour = _surface_colour(scene, hits, hit, mat, wear, yellow)
    _textures(scene, hits, hit, mat, p, colour, night)
    img = colour * _lighting(scene, hits, dirs, hit, night)
    emit = _emissive(scene, hits, hit, mat, p, img, night)
    img = _fog_and_sky(hits, dirs, hit, img, night).reshape(h, w, 3)
    if night and emit.any():
        img = _bloom(img, emit.reshape(h, w, 3))
    return _expose(img, rng, night)


def _surface_colour(scene: FrameScene, hits: R.Hits, hit, mat, wear, yellow) -> np.ndarray:
    """(N, 3) base colour per ray: the material's, yellow and worn paint, each vehicle's body colour."""
    colour = np.zeros((len(hits.t), 3))
    mi = np.where(hit, mat, 0)
    colour[hit] = M.COLOUR[mi[hit]]
    colour[hit & (mat == M.PAINT) & yellow] = M.YELLOW_PAINT
    paint = hit & (mat == M.PAINT)
    colour[paint] *= (0.55 + 0.45 * wear[paint])[:, None]
    body = hit & (hits.kind == R.BOX) & (mat == M.BODY)
    body[body] = scene.boxes["kind"][hits.obj[body]] != BOX_SIGN
    if body.any():
        cols = np.array([v.colour for v in scene.world.vehicles])
        colour[body] = cols[scene.boxes["vidx"][hits.obj[body]]]
    return colour


def _textures(scene: FrameScene, hits: R.Hits, hit, mat, p, colour: np.ndarray, night: bool) -> None:
    """Asphalt grain and patches, facade windows (lit at night), applied to ``colour`` in place."""
    g = hits.kind == R.GROUND
    if g.any():
        sg, dg = hits.s[g], hits.d[g]
        n1 = _hash_noise(np.floor(sg * 25), np.floor(dg * 25))  # grain (below a pixel near the car)
        n2 = _value_noise(sg, dg, 4.0, 31)  # smooth patches, -1..1
        n3 = _value_noise(sg, dg, 0.8, 37)
        stain = np.where(n3 > 0.75, 0.8, 1.0)  # oil stains and repaired patches
        colour[g] *= ((0.95 + 0.08 * n1 + 0.08 * n2) * stain)[:, None]
    fac = hit & (hits.kind == R.QUAD) & (mat == M.FACADE)
    if fac.any():
        o = hits.obj[fac]
        along = np.hypot(*(p[fac, :2] - scene.quads["p0"][o]).T)
        zz = p[fac, 2] - scene.quads["z0"][o]
        win = (np.mod(along, 2.0) > 0.4) & (np.mod(along, 2.0) < 1.6) & (np.mod(zz, 3.2) > 1.0) & (zz > 2.5)
        tint = _hash_noise(np.floor(o / 8), np.zeros(len(o)))[:, None]
        colour[fac] *= 0.75 + 0.5 * tint
        colour[np.flatnonzero(fac)[win]] = (0.12, 0.14, 0.18) if not night else (0.5, 0.45, 0.3)


def _lighting(scene: FrameScene, hits: R.Hits, dirs: np.ndarray, hit, night: bool) -> np.ndarray:
    """(N, 3) light per ray: the sun by day; headlights (and street lamps in town) at night."""
    nrm = hits.normal
    if not night:
        sun = np.array([-0.4, 0.3, 0.86])
        sun /= np.linalg.norm(sun)
        shade = 0.55 + 0.5 * np.clip(nrm @ sun, 0, 1)
        return shade[:, None] * np.array([1.0, 0.98, 0.95])
    dist = np.where(hit, hits.t, 1e3)
    fwd = np.clip(dirs[:, 0], 0, 1)
    beam = np.exp(-((np.arctan2(np.abs(dirs[:, 1]), np.maximum(dirs[:, 0], 1e-3)) / 0.35) ** 2))
    beam *= np.exp(-(((np.maximum(-dirs[:, 2], 0) * 0 + np.maximum(dirs[:, 2] + 0.02, 0)) / 0.05) ** 2))
    head = 2.5 * beam * fwd / (1.0 + (dist / 12.0) ** 2)
    lamps = 0.0
    if scene.world.road.urban:
        lamps = 0.08 + 0.05 * _hash_noise(np.floor(np.nan_to_num(hits.s) / 30), np.zeros(len(dirs)))
    return (0.03 + head + lamps)[:, None] * np.array([1.0, 0.92, 0.75])


def _emissive(scene: FrameScene, hits: R.Hits, hit, mat, p, img: np.ndarray, night: bool) -> np.ndarray:
    """Emissive lights, set in ``img`` in place: tail lights always a little, strongly at night (with headlights
    and street lamps, which saturate the sensor and bloom). Returns their (N, 3) glare."""
    emit = np.zeros_like(img)
    tail = hit & (mat == M.TAILLIGHT)
    img[tail] = (0.9, 0.1, 0.08) if night else (0.65, 0.08, 0.06)
    if night:
        emit[tail] = (2.5, 0.3, 0.2)
        head_l = hit & (mat == M.HEADLAMP)
        img[head_l] = (1.0, 0.97, 0.85)
        emit[head_l] = (4.0, 3.8, 3.3)
        pole = hit & (hits.kind == R.CYL) & (mat == M.POLE)
        if pole.any() and scene.world.road.urban:
            top = scene.cylinders["z1"][hits.obj[pole]] - p[pole, 2] < 0.35
            lamp = np.flatnonzero(pole)[top & (scene.cylinders["z1"][hits.obj[pole]] > 5.0)]
            img[lamp] = (1.0, 0.9, 0.7)
            emit[lamp] = (3.0, 2.6, 1.8)
    return emit


def _fog_and_sky(hits: R.Hits, dirs: np.ndarray, hit, img: np.ndarray, night: bool) -> np.ndarray:
    """Distance fog towards the horizon by day, and the sky where nothing was hit."""
    if not night:
        fog = 1 - np.exp(-np.where(hit, hits.t, np.inf) / 350.0)
        horizon = np.array([0.78, 0.8, 0.82])
        img = img * (1 - fog[:, None]) + horizon * fog[:, None]
        elev = np.clip(dirs[:, 2], 0, 1)[:, None]
        sky = horizon * (1 - elev) + np.array([0.5, 0.62, 0.8]) * elev
    else:
        sky = np.array([0.02, 0.025, 0.04]) + 0.02 * (1 - np.clip(dirs[:, 2] * 5, 0, 1))[:, None]
    img[~hit] = sky[~hit] if sky.ndim == 2 else sky
    return img


def _bloom(img: np.ndarray, emit: np.ndarray) -> np.ndarray:
    """The lights' glare spreads over the neighbourhood and clips to white at the cores ((h, w, 3) arrays)."""
    e8 = np.clip(emit * 60.0, 0, 255).astype(np.uint8)
    glow = sum(
        np.asarray(Image.fromarray(e8).filter(ImageFilter.GaussianBlur(r)), dtype=np.float64) * k
        for r, k in ((2, 0.025), (8, 0.02))
    )
    return img + glow + emit * 0.5


def _expose(img: np.ndarray, rng: np.random.Generator, night: bool) -> np.ndarray:
    """Exposure jitter and lens vignetting, then the (IMAGE_H, IMAGE_W, 3) uint8 image with sensor noise."""
    h, w = img.shape[:2]
    yy, xx = np.mgrid[0:h, 0:w]
    rr2 = ((xx - w / 2) / (w / 2)) ** 2 + ((yy - h / 2) / (h / 2)) ** 2
    img = img * (rng.uniform(0.9, 1.1) * (1.0 - 0.12 * rr2))[..., None]
    small = np.clip(img * 255.0, 0, 255).astype(np.uint8)
    big = np.asarray(Image.fromarray(small).resize((IMAGE_W, IMAGE_H), Image.BILINEAR), dtype=np.float32)
    big += rng.normal(0.0, 2.5 if not night else 3.5, big.shape).astype(np.float32)  # sensor noise
    return np.clip(big, 0, 255).astype(np.uint8)


def encode_jpeg(img: np.ndarray, quality: int = JPEG_QUALITY) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(img).save(buf, format="JPEG", quality=quality)
    return buf.getvalue()
