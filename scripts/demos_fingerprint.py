"""Fingerprints of a demonstration folder, per cell (as a run trained on the cell records them in its
metrics.json, ``provenance.demos``; docs/architecture.md, "Run folders") and for all of its cells together. Two
collections differ in exactly the cells whose lines differ (docs/training.md, "Collections").

    python scripts/demos_fingerprint.py [DEMOS] [--cells all]
    python scripts/demos_fingerprint.py data/metaworld --suite metaworld [--tasks mt21]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from modp_bench.data.store import cell_fingerprints, demos_fingerprint, load_cell_episodes
from modp_bench.errors import BenchError
from modp_bench.grid.config import cell_key, load_grid
from modp_bench.provenance import collect, markdown_footer


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("demos", type=Path, nargs="?", default=None, help="default data/demos or data/metaworld")
    ap.add_argument("--suite", choices=("grid", "metaworld"), default="grid")
    ap.add_argument("--cells", default="all", help="grid: all, or a1:e4,a2:e4,...")
    ap.add_argument("--tasks", default="mt21", help="metaworld: mt21, pretrain or a comma list")
    args = ap.parse_args(argv)
    try:
        if args.suite == "metaworld":
            from modp_bench.metaworld_suite.collect import load_task_episodes
            from modp_bench.metaworld_suite.env import AGENT_ID
            from modp_bench.metaworld_suite.tasks import parse_tasks

            args.demos = args.demos or Path("data/metaworld")
            episodes = {(AGENT_ID, t): load_task_episodes(args.demos, t) for t in parse_tasks(args.tasks)}
        else:
            args.demos = args.demos or Path("data/demos")
            grid = load_grid()
            episodes = {c: load_cell_episodes(args.demos, c[0], c[1], grid) for c in grid.parse_cells(args.cells)}
    except BenchError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    per_cell = cell_fingerprints(episodes)
    lines = [f"Demonstrations in {args.demos}: SHA-256 of each cell's episode seeds and raw actions, first 16 hex.", ""]
    lines += ["| cell | episodes | steps | fingerprint |", "|---|---:|---:|---|"]
    for c, eps in episodes.items():
        steps = sum(len(e.actions) for e in eps)
        lines.append(f"| {cell_key(*c)} | {len(eps)} | {steps} | `{per_cell[cell_key(*c)]}` |")
    lines += ["", f"All {len(episodes)} cells together (SHA-256): `{demos_fingerprint(episodes)}`", ""]
    print("\n".join(lines) + markdown_footer(collect()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
