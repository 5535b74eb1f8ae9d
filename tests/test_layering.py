"""The torch-free parts of klane (style.md §1) stay torch-free: checked in a fresh interpreter, so the result does
not depend on which tests ran before in this process."""

import subprocess
import sys

import pytest

TORCH_FREE = [
    "klane.io", "klane.geometry.bev", "klane.geometry.labels", "klane.geometry.camera", "klane.bev", "klane.labels",
    "klane.metrics", "klane.eval.evaluate", "klane.eval.tables", "klane.vis", "klane.sim", "klane.heuristic",
    "klane.stats", "klane.cli",
]


@pytest.mark.parametrize("module", TORCH_FREE)
def test_module_does_not_import_torch(module):
    code = f"import sys, {module}; sys.exit(3 if 'torch' in sys.modules else 0)"
    proc = subprocess.run([sys.executable, "-c", code], check=False, capture_output=True, text=True)
    assert proc.returncode == 0, f"{module} imports torch" if proc.returncode == 3 else proc.stderr
