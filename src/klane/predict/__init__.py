"""Running things end to end, above train and eval: one Predictor interface (a network, the heuristic, a folder of
prediction files), prediction over a split, inference on raw clouds, explaining one frame and the demo.

- ``predictor.py``: ``Predictor``, ``NetworkPredictor``, ``HeuristicPredictor``, ``FolderPredictor``.
- ``predict.py``: ``run_split`` (predict, write, score a split), ``predict`` (the EvalReport of ``klane eval``),
  ``infer_clouds`` (``klane infer``).
- ``explain.py``: ``explain_frame`` (``klane explain`` and the app's Explain panel).
- ``demo.py``: ``run_demo`` (``klane demo``).

Submodules are imported by name (``from klane.engine.predict import predict``): this file imports nothing, so
the heavy ones load only when used.
"""
