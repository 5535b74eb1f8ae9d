"""The layers of style.md §1, checked on the source: imports point downward only, no import circle, no internal
import through a public re-export module, and the torch-free parts stay torch-free (in a fresh interpreter, so the
result does not depend on which tests ran before)."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "klane"

# Bottom to top. A module may import its own layer and the layers below it; docs/architecture.md draws this.
LAYERS = [
    ("base", ["klane", "klane.constants", "klane.errors", "klane.atomic", "klane.workers", "klane.config",
              "klane.presets"]),
    ("geometry", ["klane.geometry"]),
    ("io", ["klane.io"]),
    ("sim", ["klane.sim"]),
    ("bag", ["klane.bag"]),
    ("measure", ["klane.measure"]),
    ("data", ["klane.data"]),
    ("models", ["klane.models"]),
    ("eval", ["klane.eval"]),
    ("heuristic", ["klane.heuristic"]),
    ("train", ["klane.train"]),
    ("vis", ["klane.vis"]),
    ("engine", ["klane.engine"]),
    ("app", ["klane.app"]),
    ("commands", ["klane.commands"]),
    ("cli", ["klane.cli", "klane.__main__"]),
]  # fmt: skip
# Public names users import (style.md); inside klane every import names the implementing module instead.
SHIMS = {"klane.bev", "klane.labels", "klane.metrics", "klane.compat"}
# Layers that must not import torch, and so never a torch layer, not even inside a function.
TORCH_FREE_LAYERS = {"base", "geometry", "io", "sim", "bag", "measure", "eval", "heuristic", "vis"}
TORCH_LAYERS = {"data", "models", "train", "engine"}
# Imports the layer order alone would allow but style.md forbids.
FORBIDDEN = [("models", "io"), ("models", "data"), ("models", "sim"), ("app", "train"), ("eval", "heuristic")]


def layer_of(module: str) -> str | None:
    best = None
    for layer, prefixes in LAYERS:
        for prefix in prefixes:
            if (module == prefix or module.startswith(prefix + ".")) and (best is None or len(prefix) > best[1]):
                best = (layer, len(prefix))
    return best[0] if best else None


RANK = {layer: i for i, (layer, _) in enumerate(LAYERS)}


def modules() -> dict[str, Path]:
    out = {}
    for path in sorted(SRC.rglob("*.py")):
        parts = list(path.relative_to(SRC.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def imports() -> list[tuple[str, str, bool, int]]:
    """Every klane import as (importer, imported module, inside a function, line)."""
    mods = modules()
    edges = []
    for name, path in mods.items():
        package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]

        def visit(node, in_function: bool, name: str = name, package: str = package) -> None:
            for child in ast.iter_child_nodes(node):
                inner = in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
                if isinstance(child, ast.Import):
                    targets = [alias.name for alias in child.names]
                elif isinstance(child, ast.ImportFrom):
                    base = child.module or ""
                    if child.level:
                        parts = package.split(".")[: len(package.split(".")) - (child.level - 1)]
                        base = ".".join(parts + ([base] if base else []))
                    subs = [f"{base}.{a.name}" for a in child.names if f"{base}.{a.name}" in mods]
                    targets = subs + ([base] if len(subs) < len(child.names) else [])
                else:
                    targets = []
                edges.extend((name, t, in_function, child.lineno) for t in targets if t.split(".")[0] == "klane")
                visit(child, inner, name, package)

        visit(ast.parse(path.read_text(), str(path)), False)
    return edges


EDGES = imports()


def test_every_module_has_a_layer():
    assert [m for m in modules() if m not in SHIMS and layer_of(m) is None] == []


def test_imports_point_downward():
    wrong = []
    for src, dst, _, line in EDGES:
        if src in SHIMS or dst in SHIMS:
            continue
        a, b = layer_of(src), layer_of(dst)
        if RANK[b] > RANK[a] or (a, b) in FORBIDDEN or (a in TORCH_FREE_LAYERS and b in TORCH_LAYERS):
            wrong.append(f"{src}:{line} ({a}) imports {dst} ({b})")
    assert wrong == []


def test_no_internal_import_through_a_public_shim():
    assert [f"{src}:{line} imports {dst}" for src, dst, _, line in EDGES if dst in SHIMS and src not in SHIMS] == []


def test_no_import_circle():
    graph: dict[str, set[str]] = {}
    mods = modules()
    for src, dst, _, _ in EDGES:
        if dst in mods and dst != src:
            graph.setdefault(src, set()).add(dst)
    # Tarjan's strongly connected components: a component of more than one module is a circle.
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    circles = []

    def connect(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in graph.get(v, ()):
            if w not in index:
                connect(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                circles.append(sorted(component))

    for v in mods:
        if v not in index:
            connect(v)
    assert circles == []


TORCH_FREE = [
    "klane.io", "klane.io.stats", "klane.io.prediction", "klane.geometry.bev", "klane.geometry.labels",
    "klane.geometry.camera", "klane.bev", "klane.labels", "klane.metrics", "klane.eval.evaluate", "klane.eval.tables",
    "klane.vis", "klane.vis.explain", "klane.vis.stats", "klane.sim", "klane.heuristic", "klane.config",
    "klane.presets.demo", "klane.cli", "klane.measure.realism", "klane.measure.scenes",
]  # fmt: skip


@pytest.mark.parametrize("module", TORCH_FREE)
def test_module_does_not_import_torch(module):
    code = f"import sys, {module}; sys.exit(3 if 'torch' in sys.modules else 0)"
    proc = subprocess.run([sys.executable, "-c", code], check=False, capture_output=True, text=True)
    assert proc.returncode == 0, f"{module} imports torch" if proc.returncode == 3 else proc.stderr
