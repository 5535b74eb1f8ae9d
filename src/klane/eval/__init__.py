"""Benchmark evaluation (no torch): per-frame scores (metrics.py), aggregation over a split (evaluate.py),
Table 1 rendering (tables.py). The public entry point is ``klane.metrics``; ``klane.eval.run`` (owner: train)
runs a network over a split. Keep this file free of imports so ``import klane.eval.run`` stays light.
"""
