"""Exporting a network, one feature across the layers (torch):

- ``onnx.py`` (beside the models): ``onnx_bytes`` / ``export_onnx``, the graph of a (fused) network.
- ``checked.py``: ``export_onnx_checked`` (``klane export --onnx``), the graph run with onnxruntime and compared
  with the torch module's decoded map before it is written.

Submodules are imported by name; this file imports nothing. The safetensors export is klane.models.checkpoint's.
"""
