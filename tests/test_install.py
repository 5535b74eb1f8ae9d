"""A normal (non-editable) install finds every preset and the app's static files: built from a copy of the source
with pip, then imported in a fresh interpreter that sees only the install folder and the standard library."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import klane
from klane.models.zoo import ZOO

REPO = Path(__file__).resolve().parents[1]
SOURCE_PRESETS = sorted(
    p.stem.replace("_", "-") for p in (REPO / "src/klane/presets").glob("*.py") if not p.name.startswith("_")
)
SOURCE_STATIC = sorted(p.name for p in (REPO / "src/klane/app/static").iterdir() if p.is_file())

PROBE = """
import json, sys
from pathlib import Path
sys.path.insert(0, sys.argv[1])
import importlib.metadata
import klane, klane.app
from klane.config import load_preset, preset_names
names = preset_names()
loaded = [load_preset(name).name for name in names]
static = sorted(p.name for p in (Path(klane.app.__file__).parent / "static").iterdir() if p.is_file())
zoo = sorted(p.name for p in (Path(klane.__file__).parent / "models" / "zoo").glob("*.pt"))
print(json.dumps({"file": klane.__file__, "presets": names, "loaded": loaded, "static": static, "zoo": zoo,
                  "torch": "torch" in sys.modules, "version": klane.__version__,
                  "dist_version": importlib.metadata.version("klane")}))
"""


@pytest.mark.slow
def test_wheel_install_finds_presets_and_static_files(tmp_path):
    source = tmp_path / "source"
    # A copy, so the build writes its build/ and egg-info folders there and not into the checkout.
    shutil.copytree(REPO / "src", source / "src", ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
    for name in ("pyproject.toml", "README.md", "LICENSE"):
        shutil.copy(REPO / name, source / name)
    target = tmp_path / "site"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "install",
            "--quiet",
            "--no-deps",
            "--no-build-isolation",
            "--no-compile",
            "--target",
            str(target),
            str(source),
        ],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    # -I -S: no site-packages, no PYTHONPATH, no current directory: only the install folder and the stdlib.
    proc = subprocess.run(
        [sys.executable, "-I", "-S", "-c", PROBE, str(target)],
        capture_output=True,
        text=True,
        check=False,
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr
    found = json.loads(proc.stdout)
    assert Path(found["file"]).is_relative_to(target), found["file"]
    assert found["presets"] == SOURCE_PRESETS and len(SOURCE_PRESETS) >= 10
    assert found["loaded"] == [load_name(n) for n in SOURCE_PRESETS]
    assert found["static"] == SOURCE_STATIC and "index.html" in found["static"]
    assert found["zoo"] == sorted(m.file for m in ZOO) == ["sim-drives-rnf.pt", "sim-drives.pt"]  # package data
    assert not found["torch"]
    assert found["dist_version"] == found["version"] == klane.__version__  # one source: klane.__version__


def load_name(preset: str) -> str:
    from klane.config import load_preset

    return load_preset(preset).name
