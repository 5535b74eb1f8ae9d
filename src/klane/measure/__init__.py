"""klane.measure: figures of a WRITTEN K-Lane tree, taken the same way on a real tree and on a K-Lane-Sim tree so
the two can be set side by side (numpy only; reads the tree through klane.io, never a generator's internals).

- :mod:`klane.measure.realism` -- the lidar figures (intensity of asphalt and paint, first ring, beam phase, ...).
- :mod:`klane.measure.scenes` -- occlusion levels and frames without a vehicle in the ROI.
"""
