"""Explaining a network's decision on one frame, one feature across the layers:

- ``capture.py`` (torch, beside the models): forward hooks that record block features and attention
  (``capture(model, batch, query) -> Explanation``); the outputs are unchanged.
- ``pictures.py`` (no torch, beside vis): the pictures of an Explanation.
- ``frame.py`` (torch): ``explain_frame``, a frame of a tree loaded the way every predictor loads it, captured and
  drawn (``klane explain`` and the app's Explain panel).

Submodules are imported by name; this file imports nothing.
"""
