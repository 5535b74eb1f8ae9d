"""``klane models``: every network name with its parameter count and GFLOPs per frame."""

from __future__ import annotations

import argparse
import json

NAME = "models"
HELP = "list every network (name, input, parameters, GFLOPs per frame)"
DESCRIPTION = (
    "List the networks klane.models.build() knows, with parameters and GFLOPs per frame at full size "
    "(torch.utils.flop_counter, 2 FLOPs per multiply-add; computed on the meta device, no weights allocated). "
    "A RowRef network's lane Transformer is counted with all six lanes present (its most work)."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("names", nargs="*", metavar="NAME", help="only these networks (default: all)")
    parser.add_argument("--json", action="store_true", help="print a JSON list instead of a table")


def run(args: argparse.Namespace) -> int:
    from klane.models import names
    from klane.models.cost import cost_table

    valid = names()
    chosen = args.names or valid
    for name in chosen:
        if name not in valid:
            raise ValueError(f"unknown model {name!r}; choose from {', '.join(valid)}")
    rows = []
    for name, (params, flops) in cost_table(chosen).items():
        rows.append(
            {
                "name": name,
                "input": "pillars" if name.startswith("pillars") else "proj",
                "parameters": params,
                "gflops": round(flops / 1e9, 2),
            }
        )
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    width = max(len("name"), *(len(r["name"]) for r in rows))  # -rowref names are the longest
    print(f"{'name':<{width}} {'input':<8} {'parameters':>12} {'GFLOPs':>8}")
    for r in rows:
        print(f"{r['name']:<{width}} {r['input']:<8} {r['parameters']:>12,} {r['gflops']:>8.1f}")
    return 0
