"""Public label helpers (implemented in klane.geometry.labels): grid geometry, existence columns, validation,
polylines <-> label with the K-Lane rasterisation rule."""

from klane.geometry.labels import *
from klane.geometry.labels import __all__  # noqa: F401
