"""Camera messages -> the JPEG bytes of ``frontal_img_<ts>.jpg`` (JPEG data kept byte for byte, never re-encoded).

sensor_msgs/CompressedImage whose data already is a colour JPEG is written as it is. A grey or CMYK JPEG, another
compressed format (PNG) and raw sensor_msgs/Image (rgb8, bgr8, rgba8, bgra8, mono8, mono16 and their OpenCV names)
are encoded as an RGB JPEG at quality 95, as OpenCV's imwrite in the published node does.
"""

from __future__ import annotations

import contextlib
import io
from collections.abc import Iterator

import numpy as np
from PIL import Image, UnidentifiedImageError

COMPRESSED = "sensor_msgs/msg/CompressedImage"
RAW = "sensor_msgs/msg/Image"
IMAGE_TYPES = (COMPRESSED, RAW)
JPEG_QUALITY = 95
MAX_IMAGE_PIXELS = 1 << 26  # 67 Mpx (8192 x 8192); K-Lane's camera has 2.3 Mpx, an 8K UHD frame 33 Mpx
JPEG_MAX_SIDE = 65_500  # the most pixels a JPEG can have on a side (libjpeg's JPEG_MAX_DIMENSION)
_JPEG_MAGIC = b"\xff\xd8\xff"
_GREY16_MODES = ("I;16", "I;16L", "I;16B", "I;16N", "I")  # a 16-bit grey PNG opens as one of these
_JPEG_END = b"\xff\xd9"
# encoding -> (channels, numpy dtype, channel order to RGB(A) or None for grey)
_RAW_ENCODINGS = {
    "rgb8": (3, "u1", (0, 1, 2)),
    "bgr8": (3, "u1", (2, 1, 0)),
    "8uc3": (3, "u1", (2, 1, 0)),  # OpenCV's default channel order is BGR
    "rgba8": (4, "u1", (0, 1, 2)),
    "bgra8": (4, "u1", (2, 1, 0)),
    "8uc4": (4, "u1", (2, 1, 0)),
    "mono8": (1, "u1", None),
    "8uc1": (1, "u1", None),
    "mono16": (1, "u2", None),
    "16uc1": (1, "u2", None),
}


@contextlib.contextmanager
def open_image(data: bytes, what: str) -> Iterator[Image.Image]:
    """The image of encoded bytes, its size checked against ``MAX_IMAGE_PIXELS`` from the header, before anything
    is decoded (a 400 KB PNG can claim 20000 x 20000 pixels: 1.2 GB decoded).

    Raises:
        ValueError: unreadable, or more pixels than the limit (naming ``what``).
    """
    try:
        with Image.open(io.BytesIO(data)) as img:
            width, height = img.size
            if width * height > MAX_IMAGE_PIXELS:
                raise ValueError(
                    f"{what}: image of {width} x {height} pixels, more than the limit of {MAX_IMAGE_PIXELS} "
                    "(a decompression bomb, or not a camera image)"
                )
            yield img
    except Image.DecompressionBombError as exc:  # Pillow's own check, at twice its limit, comes first
        raise ValueError(f"{what}: image of more than the limit of {MAX_IMAGE_PIXELS} pixels ({exc})") from None
    except (UnidentifiedImageError, OSError, SyntaxError) as exc:
        raise ValueError(f"{what}: not a readable image ({exc})") from None


def image_jpeg(msg, msgtype: str, topic: str) -> tuple[bytes, tuple[int, int]]:
    """The JPEG file bytes of a camera message and the image size.

    Returns:
        (JPEG bytes, (width, height) in pixels).

    Raises:
        ValueError: unreadable image data or an unsupported raw encoding (naming the topic).
    """
    if msgtype == COMPRESSED:
        data = np.asarray(msg.data, dtype=np.uint8).tobytes()
        what = f"{topic}: CompressedImage ({msg.format!r})"
        with open_image(data, what) as img:
            if data.startswith(_JPEG_MAGIC) and img.format == "JPEG" and img.mode == "RGB":
                if not data.rstrip(b"\x00").endswith(_JPEG_END):
                    raise ValueError(f"{what}: not a readable image (truncated JPEG: no end-of-image marker)")
                return data, img.size
            return _encode(to_rgb(img), what), img.size
    rgb = raw_image_rgb(msg, topic)
    return _encode(Image.fromarray(rgb), f"{topic}: Image ({msg.encoding!r})"), (rgb.shape[1], rgb.shape[0])


def to_rgb(img: Image.Image) -> Image.Image:
    """An RGB copy of a decoded image; 16-bit grey scaled to 8 bits as raw mono16 is (the high byte), where
    Pillow's own conversion clips every value over 255 to white."""
    if img.mode in _GREY16_MODES:
        grey = (np.clip(np.asarray(img).astype(np.int64), 0, 65535) >> 8).astype(np.uint8)
        return Image.fromarray(grey).convert("RGB")
    return img.convert("RGB")


def raw_image_rgb(msg, topic: str) -> np.ndarray:
    """A sensor_msgs/Image as (H, W, 3) uint8 RGB (grey and 16-bit images scaled to 8 bits)."""
    encoding = str(msg.encoding).lower()
    if encoding not in _RAW_ENCODINGS:
        raise ValueError(
            f"{topic}: Image encoding {msg.encoding!r} is not supported; expected one of {', '.join(_RAW_ENCODINGS)}"
        )
    channels, kind, order = _RAW_ENCODINGS[encoding]
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    dtype = np.dtype((">" if msg.is_bigendian else "<") + kind)
    row_bytes = width * channels * dtype.itemsize
    data = np.asarray(msg.data, dtype=np.uint8).reshape(-1)
    if height < 1 or width < 1 or step < row_bytes or len(data) < height * step:
        raise ValueError(
            f"{topic}: Image {width} x {height} {msg.encoding} with step {step} needs {height * max(step, row_bytes)} "
            f"data bytes, found {len(data)}"
        )
    rows = data[: height * step].reshape(height, step)[:, :row_bytes]
    pixels = np.frombuffer(rows.tobytes(), dtype=dtype).reshape(height, width, channels)
    if dtype.itemsize == 2:
        pixels = (pixels >> 8).astype(np.uint8)
    if order is None:
        return np.repeat(pixels, 3, axis=2)
    return np.ascontiguousarray(pixels[:, :, list(order)])


def _encode(img: Image.Image, what: str) -> bytes:
    width, height = img.size
    if max(width, height) > JPEG_MAX_SIDE:
        raise ValueError(
            f"{what}: image of {width} x {height} pixels; a JPEG (frontal_img) has at most "
            f"{JPEG_MAX_SIDE} pixels on a side"
        )
    buf = io.BytesIO()
    img.save(buf, format="JPEG", quality=JPEG_QUALITY)
    return buf.getvalue()


def jpeg_size(data: bytes, what: str) -> tuple[int, int]:
    """(width, height) of JPEG bytes (read from the header only)."""
    with open_image(data, what) as img:
        if img.format != "JPEG":
            raise ValueError(f"{what}: image format {img.format}, expected JPEG")
        return img.size
