"""The layers of docs/architecture.md, checked on the source: imports point downward only, no import circle, no internal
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
# A name covers that module and everything under it, except the root package "klane", which is only itself: a new
# top-level module or package must be placed here (as a prefix, "klane" covered every module, so no module could
# be unplaced and a new package silently joined the bottom layer).
LAYERS = [
    (
        "base",
        [
            "klane",
            "klane.constants",
            "klane.errors",
            "klane.atomic",
            "klane.workers",
            "klane.outputs",
            "klane.journal",
            "klane.config",
            "klane.presets",
        ],
    ),
    ("geometry", ["klane.geometry"]),
    ("io", ["klane.io"]),
    ("sim", ["klane.sim"]),
    ("bag", ["klane.bag"]),
    ("measure", ["klane.measure"]),
    ("data", ["klane.data"]),
    ("models", ["klane.models", "klane.explain.capture", "klane.export", "klane.export.onnx"]),
    ("eval", ["klane.eval"]),
    ("heuristic", ["klane.heuristic"]),
    ("predict", ["klane.predict", "klane.predict.predictor", "klane.predict.split"]),
    ("inference", ["klane.inference"]),
    ("train", ["klane.train"]),
    ("vis", ["klane.vis", "klane.explain", "klane.explain.pictures"]),
    ("network", ["klane.predict.network", "klane.explain.frame", "klane.export.checked"]),
    ("demo", ["klane.demo"]),
    ("app", ["klane.app"]),
    ("commands", ["klane.commands"]),
    ("cli", ["klane.cli", "klane.__main__"]),
]
ROOT = "klane"
# Public names users import (docs/architecture.md); inside klane every import names the implementing module instead.
SHIMS = {"klane.bev", "klane.labels", "klane.metrics", "klane.compat"}
# Layers that must not import torch, and so never a torch layer, not even inside a function.
TORCH_FREE_LAYERS = {"base", "geometry", "io", "sim", "bag", "measure", "eval", "heuristic", "predict", "vis"}
TORCH_LAYERS = {"data", "models", "inference", "train", "network", "demo"}
# Imports the layer order alone would allow but docs/architecture.md forbids.
FORBIDDEN = [("models", "io"), ("models", "data"), ("models", "sim"), ("app", "train"), ("eval", "heuristic")]
RANK = {layer: i for i, (layer, _) in enumerate(LAYERS)}


def layer_of(module: str) -> str | None:
    best = None
    for layer, prefixes in LAYERS:
        for prefix in prefixes:
            covers = module == prefix or (prefix != ROOT and module.startswith(prefix + "."))
            if covers and (best is None or len(prefix) > best[1]):
                best = (layer, len(prefix))
    return best[0] if best else None


def modules(src: Path = SRC) -> dict[str, Path]:
    """Every module of the package at ``src`` (a folder named klane), by dotted name."""
    out = {}
    for path in sorted(src.rglob("*.py")):
        parts = list(path.relative_to(src.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def imports(mods: dict[str, Path]) -> list[tuple[str, str, bool, int]]:
    """Every import of ``mods`` as (importer, imported module, inside a function, line): klane's, and torch."""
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
                edges.extend(
                    (name, t, in_function, child.lineno) for t in targets if t.split(".")[0] in (ROOT, "torch")
                )
                visit(child, inner, name, package)

        visit(ast.parse(path.read_text(), str(path)), False)
    return edges


def unplaced(mods: dict[str, Path]) -> list[str]:
    return [m for m in mods if m not in SHIMS and layer_of(m) is None]


def upward_imports(edges) -> list[str]:
    """Imports that point up a layer, are forbidden, or bring torch (or a torch layer) into a torch-free layer."""
    wrong = []
    for src, dst, _, line in edges:
        if src in SHIMS or dst in SHIMS:
            continue
        a = layer_of(src)
        if dst.split(".")[0] == "torch":
            if a in TORCH_FREE_LAYERS:
                wrong.append(f"{src}:{line} ({a}) imports {dst}")
            continue
        b = layer_of(dst)
        if b is None or RANK[b] > RANK[a] or (a, b) in FORBIDDEN or (a in TORCH_FREE_LAYERS and b in TORCH_LAYERS):
            wrong.append(f"{src}:{line} ({a}) imports {dst} ({b})")
    return wrong


def reaches(mods: dict[str, Path], edges) -> list[str]:
    """Imports each allowed on its own that together bring in a layer FORBIDDEN to the importer: a module whose
    import closure (every klane module it imports, directly or through others, top level or inside a function)
    holds one, named with the shortest chain. A direct forbidden import is upward_imports'."""
    graph: dict[str, set[str]] = {}
    for src, dst, _, _ in edges:
        if dst in mods and dst != src and src not in SHIMS and dst not in SHIMS:
            graph.setdefault(src, set()).add(dst)
    wrong = []
    for start in mods:
        banned = {b for a, b in FORBIDDEN if a == layer_of(start)}
        parent: dict[str, str | None] = {start: None}
        queue = [start]
        while banned and queue:
            v = queue.pop(0)
            for w in sorted(graph.get(v, ())):
                if w in parent:
                    continue
                parent[w] = v
                if layer_of(w) not in banned:
                    queue.append(w)
                elif v != start:
                    chain = [w]
                    while chain[-1] != start:
                        chain.append(parent[chain[-1]])
                    wrong.append(f"{start} ({layer_of(start)}) reaches {w} ({layer_of(w)}): {' -> '.join(chain[::-1])}")
                    banned = set()
                    break
    return wrong


def shim_imports(edges) -> list[str]:
    return [f"{src}:{line} imports {dst}" for src, dst, _, line in edges if dst in SHIMS and src not in SHIMS]


def _import_graph(mods: dict[str, Path], edges) -> dict[str, set[str]]:
    """Each module's imports of other modules of the package."""
    graph: dict[str, set[str]] = {}
    for src, dst, _, _ in edges:
        if dst in mods and dst != src:
            graph.setdefault(src, set()).add(dst)
    return graph


def _pop_component(stack: list[str], v: str) -> list[str]:
    """Tarjan's component rooted at ``v``: the stack popped down to ``v``, in the order popped."""
    component = []
    while True:
        w = stack.pop()
        component.append(w)
        if w == v:
            break
    return component


def circles(mods: dict[str, Path], edges) -> list[list[str]]:
    graph = _import_graph(mods, edges)
    # Tarjan's strongly connected components: a component of more than one module is a circle.
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    found = []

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
            component = _pop_component(stack, v)
            if len(component) > 1:
                found.append(sorted(component))

    for v in mods:
        if v not in index:
            connect(v)
    return found


MODS = modules()
EDGES = imports(MODS)


def test_every_module_has_a_layer():
    assert unplaced(MODS) == []


def test_imports_point_downward():
    assert upward_imports(EDGES) == []


def test_no_forbidden_layer_in_an_import_closure():
    assert reaches(MODS, EDGES) == []


def test_no_internal_import_through_a_public_shim():
    assert shim_imports(EDGES) == []


def test_no_import_circle():
    assert circles(MODS, EDGES) == []


PLANTED = {
    # a new top-level package nobody placed (the old "klane" prefix put it in base)
    "newpkg/__init__.py": "",
    "newpkg/tool.py": "import numpy\n",
    # io reaching up into the network predictor, inside a function
    "io/_planted_up.py": "def f():\n    from klane.predict import network\n",
    # app importing the demo (lower, allowed), which imports train: app reaches train through it
    "app/_planted_reach.py": "def f():\n    from klane.demo import run_demo\n",
    # a torch-free layer importing torch, and one importing a torch layer
    "geometry/_planted_torch.py": "import torch.nn\n",
    "vis/_planted_data.py": "from klane.data import collate\n",
    # models reading io (forbidden although io is lower)
    "models/_planted_io.py": "from klane.io import read_label\n",
    # an internal import through a public re-export module
    "sim/_planted_shim.py": "from klane.bev import project\n",
    # a circle inside one layer
    "eval/_planted_a.py": "from klane.eval import _planted_b\n",
    "eval/_planted_b.py": "from . import _planted_a\n",
}


@pytest.fixture(scope="module")
def planted_tree(tmp_path_factory) -> dict[str, Path]:
    """A copy of klane's sources with one violation of each rule planted in it."""
    root = tmp_path_factory.mktemp("layering") / "klane"
    for path in SRC.rglob("*.py"):
        target = root / path.relative_to(SRC)
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes(path.read_bytes())
    for rel, text in PLANTED.items():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_text(text)
    return modules(root)


@pytest.mark.slow  # ~0.9 s
def test_planted_violations_fail(planted_tree):
    """Each check reports exactly the violation planted in a copy of the real tree, and nothing else."""
    edges = imports(planted_tree)
    assert unplaced(planted_tree) == ["klane.newpkg", "klane.newpkg.tool"]
    assert sorted(upward_imports(edges)) == [
        "klane.geometry._planted_torch:1 (geometry) imports torch.nn",
        "klane.io._planted_up:2 (io) imports klane.predict.network (network)",
        "klane.models._planted_io:1 (models) imports klane.io (io)",
        "klane.vis._planted_data:1 (vis) imports klane.data (data)",
    ]
    assert reaches(planted_tree, edges) == [
        "klane.app._planted_reach (app) reaches klane.train (train): klane.app._planted_reach -> klane.demo -> klane.train"
    ]
    assert shim_imports(edges) == ["klane.sim._planted_shim:1 imports klane.bev"]
    assert circles(planted_tree, edges) == [["klane.eval._planted_a", "klane.eval._planted_b"]]


TORCH_FREE = [
    "klane.io",
    "klane.io.stats",
    "klane.io.prediction",
    "klane.geometry.bev",
    "klane.geometry.labels",
    "klane.geometry.camera",
    "klane.bev",
    "klane.labels",
    "klane.metrics",
    "klane.eval.evaluate",
    "klane.eval.tables",
    "klane.vis",
    "klane.explain.pictures",
    "klane.vis.stats",
    "klane.sim",
    "klane.heuristic",
    "klane.config",
    "klane.presets.demo",
    "klane.cli",
    "klane.measure.realism",
    "klane.measure.scenes",
    "klane.predict.predictor",
    "klane.predict.split",
    "klane.commands.heuristic",
    "klane.commands.eval",
]


@pytest.mark.slow  # ~4.8 s
@pytest.mark.parametrize("module", TORCH_FREE)
def test_module_does_not_import_torch(module):
    code = f"import sys, {module}; sys.exit(3 if 'torch' in sys.modules else 0)"
    proc = subprocess.run([sys.executable, "-c", code], check=False, capture_output=True, text=True)
    assert proc.returncode == 0, f"{module} imports torch" if proc.returncode == 3 else proc.stderr
