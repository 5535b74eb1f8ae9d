"""Pure-numpy geometry (no torch): BEV rasters (bev.py), label grid geometry (labels.py), camera projection
(camera.py). Import the submodules directly; this package imports none of them."""
