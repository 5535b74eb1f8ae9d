"""Predicting lanes: one Predictor interface (a network, the heuristic, a folder of prediction files), prediction
over a split and inference on raw clouds.

- ``predictor.py`` (no torch): ``Predictor``, ``HeuristicPredictor``, ``FolderPredictor``, ``feed_frames``.
- ``split.py`` (no torch): ``run_split`` (predict, write, score a split), ``report_split`` (the EvalReport of
  ``klane eval``), ``infer_clouds`` (``klane infer``).
- ``network.py`` (torch): ``NetworkPredictor``, its DataLoader feed, ``predict`` (a network's EvalReport, with
  GFLOPs).

Submodules are imported by name (``from klane.predict.split import run_split``): this file imports nothing, so
the heuristic's road never loads torch.
"""
