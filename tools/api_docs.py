"""Build klane's API reference from the docstrings with pdoc: klane.io, klane.bev, klane.labels, klane.metrics,
klane.models and klane.heuristic, as HTML in build/api/ (git-ignored).

    python3 tools/api_docs.py [--out build/api]

Any warning (a module that fails to import, an unresolved link, a bad annotation) is an error: the build exits 1
and names it, so CI (.ci/run) fails on a docstring that no longer builds cleanly. Docstrings are Google style.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

MODULES = ("klane.io", "klane.bev", "klane.labels", "klane.metrics", "klane.models", "klane.heuristic")
REPO = Path(__file__).resolve().parents[1]


def build(out: Path, modules: tuple[str, ...] = MODULES) -> list[str]:
    """Write the reference of ``modules`` into ``out``; returns the warnings pdoc raised (empty when clean)."""
    import pdoc
    import pdoc.render

    sys.path.insert(0, str(REPO / "src"))  # the checkout's sources, whatever is installed
    pdoc.render.configure(docformat="google", footer_text="klane API reference")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        pdoc.pdoc(*modules, output_directory=out)
    return [f"{w.category.__name__}: {w.message}" for w in caught]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=REPO / "build" / "api", help="output folder (default build/api)")
    args = parser.parse_args(argv)
    problems = build(args.out)
    for line in problems:
        print(f"api docs: {line}", file=sys.stderr)
    if problems:
        print(f"api docs: {len(problems)} warnings; the reference must build without any", file=sys.stderr)
        return 1
    print(f"api docs: wrote {args.out}/index.html ({', '.join(MODULES)})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
