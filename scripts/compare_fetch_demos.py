"""How different the Fetch variants' demonstrations are: identical episodes per pair and env.

For every env of the grid and every pair of Fetch variants (a1, a2, a3) this compares the collected
demonstrations seed by seed (`modp-bench collect` uses the same demo seeds in every cell) and counts the seeds
whose action sequences are bitwise equal. A variant whose joint bounds the expert never reaches produces a1's
demonstrations exactly; this is the check behind the table in docs/experts.md ("how different the Fetch
variants are").

    python scripts/compare_fetch_demos.py [--demos data/demos]
"""

from __future__ import annotations

import argparse
import itertools
import sys
from pathlib import Path

import numpy as np

from modp_bench.data.store import load_cell_episodes
from modp_bench.errors import BenchError
from modp_bench.grid.config import load_grid
from modp_bench.provenance import collect, markdown_footer

FETCH_VARIANTS = ("a1", "a2", "a3")


def identical_episodes(a: dict[int, np.ndarray], b: dict[int, np.ndarray]) -> tuple[int, int]:
    """(seeds whose actions are bitwise equal, seeds both cells demonstrated); a, b: demo seed -> actions."""
    common = sorted(set(a) & set(b))
    same = sum(1 for s in common if a[s].shape == b[s].shape and np.array_equal(a[s], b[s]))
    return same, len(common)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--demos", type=Path, default=Path("data/demos"))
    args = parser.parse_args(argv)
    grid = load_grid()
    envs = list(grid.envs)
    try:  # each cell is read once; every pair of variants is compared from these
        actions = {
            (agent, env): {ep.seed: ep.actions for ep in load_cell_episodes(args.demos, agent, env, grid)}
            for agent in FETCH_VARIANTS
            for env in envs
        }
    except BenchError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    lines = ["| pair | " + " | ".join(envs) + " |", "|---|" + "---|" * len(envs)]
    for x, y in itertools.combinations(FETCH_VARIANTS, 2):
        row = ["{}/{}".format(*identical_episodes(actions[(x, env)], actions[(y, env)])) for env in envs]
        lines.append(f"| {x} = {y} | " + " | ".join(row) + " |")
    prov = collect(" ".join(["python scripts/compare_fetch_demos.py", *(sys.argv[1:] if argv is None else argv)]))
    print(f"Identical demonstration episodes (bitwise-equal actions, same demo seed) in {args.demos}:\n")
    print("\n".join(lines))
    print(markdown_footer(prov))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
