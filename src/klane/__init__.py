"""klane: an open devkit for lidar lane detection (K-Lane format, benchmark, networks, simulator, app)."""

__version__ = "0.5.4"
