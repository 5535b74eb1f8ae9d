"""A sequence's sensor file (``train/seq_N/sensor.txt``): what the sequence was recorded with.

K-Lane itself has no such file: every frame is an Ouster OS2-64 cloud of 131072 points and a 1920 x 1200 camera
image, and that is what a sequence without the file is checked against. A sequence recorded with another lidar or
camera (``klane import-bag``) says so here, so that ``klane check`` validates its frames against its own sensor::

    # klane sensor file: what this sequence was recorded with (klane check validates its frames against it)
    points_per_frame: 57600
    camera: 1280x720

``camera: none`` marks a lidar-only sequence. The published loaders ignore the file (our convention).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

from klane.atomic import atomic_write_text
from klane.constants import CAMERA_SIZE, POINTS_PER_FRAME
from klane.io.files import read_regular
from klane.io.text import text_lines

MAX_SENSOR_BYTES = 1 << 16  # a sensor.txt is a few lines

SENSOR_FILE = "sensor.txt"
KLANE_CAMERA_SIZE = CAMERA_SIZE
_HEADER = "# klane sensor file: what this sequence was recorded with (klane check validates its frames against it)\n"


@dataclass(frozen=True)
class SensorSpec:
    """The sensor of one sequence.

    Attributes:
        points_per_frame: points in every cloud (organised clouds keep their no-return points, so it is fixed).
        camera_size: (width, height) of every camera image in pixels, or None for a sequence without a camera.
    """

    points_per_frame: int = POINTS_PER_FRAME
    camera_size: tuple[int, int] | None = KLANE_CAMERA_SIZE

    def __post_init__(self):
        if not isinstance(self.points_per_frame, int) or self.points_per_frame < 1:
            raise ValueError(f"points_per_frame {self.points_per_frame!r}; expected a positive integer")
        if self.camera_size is not None:
            w, h = self.camera_size
            if not all(isinstance(v, int) and v >= 1 for v in (w, h)):
                raise ValueError(f"camera size {self.camera_size!r}; expected (width, height) in pixels")
            object.__setattr__(self, "camera_size", (w, h))


KLANE_SENSOR = SensorSpec()


def format_sensor(spec: SensorSpec) -> str:
    camera = "none" if spec.camera_size is None else f"{spec.camera_size[0]}x{spec.camera_size[1]}"
    return f"{_HEADER}points_per_frame: {spec.points_per_frame}\ncamera: {camera}\n"


def parse_sensor(text: str, path: Path | str = SENSOR_FILE) -> SensorSpec:
    values: dict[str, str] = {}
    for line_no, line in enumerate(text_lines(text), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        key, sep, value = (part.strip() for part in line.partition(":"))
        if not sep or key not in ("points_per_frame", "camera"):
            raise ValueError(f"{path}: line {line_no}: {line!r}; expected 'points_per_frame: N' or 'camera: WxH'")
        if key in values:
            raise ValueError(f"{path}: line {line_no}: {key} given twice")
        values[key] = value
    missing = [k for k in ("points_per_frame", "camera") if k not in values]
    if missing:
        raise ValueError(f"{path}: missing {', '.join(missing)}; expected 'points_per_frame: N' and 'camera: WxH'")
    points = values["points_per_frame"]
    if not (points.isascii() and points.isdigit()) or int(points) < 1:
        raise ValueError(f"{path}: points_per_frame {points!r}; expected a positive integer")
    camera = values["camera"].lower()
    if camera == "none":
        return SensorSpec(int(points), None)
    w, sep, h = camera.partition("x")
    if not (sep and camera.isascii() and w.isdigit() and h.isdigit() and int(w) >= 1 and int(h) >= 1):
        raise ValueError(f"{path}: camera {values['camera']!r}; expected WIDTHxHEIGHT in pixels (e.g. 1920x1200)")
    return SensorSpec(int(points), (int(w), int(h)))


def read_sensor(seq_dir: str | os.PathLike) -> SensorSpec:
    """The sensor of the sequence folder ``seq_dir``: its sensor.txt, or K-Lane's OS2-64 and camera when absent.

    Raises:
        ValueError: the file is malformed (names the file, the line and what was expected).
    """
    path = Path(seq_dir) / SENSOR_FILE
    if not path.is_file():
        return KLANE_SENSOR
    try:
        text = read_regular(path, MAX_SENSOR_BYTES).decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path}: not UTF-8 text ({exc})") from None
    return parse_sensor(text, path)


def write_sensor(seq_dir: str | os.PathLike, spec: SensorSpec, overwrite: bool = False) -> Path:
    """Write ``seq_dir/sensor.txt`` atomically (refuses to replace one unless ``overwrite``)."""
    return atomic_write_text(Path(seq_dir) / SENSOR_FILE, format_sensor(spec), overwrite=overwrite)


def sequence_sensors(
    root: str | os.PathLike, sequences: Iterable[str], report: Callable[[str], None]
) -> dict[str, SensorSpec]:
    """Every sequence's sensor for ``klane check``; a malformed file is passed to ``report`` (then K-Lane's)."""
    sensors = {}
    for seq in sequences:
        try:
            sensors[seq] = read_sensor(Path(root) / "train" / seq)
        except (ValueError, OSError) as exc:
            report(f"{seq}: {exc}")
            sensors[seq] = KLANE_SENSOR
    return sensors
