"""Benchmark evaluation (no torch): per-frame scores (metrics.py), aggregation over a split (evaluate.py),
Table 1 rendering (tables.py). The public entry point is ``klane.metrics``. eval scores predictions and never runs a
network (that is klane.predict's).
"""
