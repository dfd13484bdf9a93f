"""Per cell: demonstration steps whose observation (under an interface) is within --tol of the step before's while
the expert's action changes by more than --jump: phase changes the policies cannot see (docs/training.md).

    python scripts/phase_ambiguity.py [--demos data/demos] [--cells all] [--interface shared] [--tol 0.002] [--jump 0.5]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from modp_bench.data.store import load_cell_episodes
from modp_bench.grid.config import cell_key, load_grid
from modp_bench.interface import get_interface
from modp_bench.provenance import collect, markdown_footer


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--demos", type=Path, default=Path("data/demos"))
    parser.add_argument("--cells", default="all")
    parser.add_argument("--interface", default="shared")
    parser.add_argument("--tol", type=float, default=0.002, help="max |difference| of the two observations")
    parser.add_argument("--jump", type=float, default=0.5, help="min max |difference| of the two actions")
    args = parser.parse_args(argv)
    grid = load_grid()
    iface = get_interface(args.interface, grid, "--interface")
    print(f"Steps whose observation is within {args.tol} of the step before's while the action changes by more")
    print(f"than {args.jump} (max over entries), in the `{args.interface}` interface, demonstrations in {args.demos}.")
    print()
    print("| cell | episodes with such a step | such steps / all steps |")
    print("|---|---:|---:|")
    for agent, env in grid.parse_cells(args.cells):
        episodes = load_cell_episodes(args.demos, agent, env, grid, iface)
        hits = flagged = steps = 0
        for ep in episodes:
            n = len(ep.actions)
            obs = np.concatenate([ep.agent_obs, ep.env_obs], axis=1)[:n]
            same = np.abs(obs[1:] - obs[:-1]).max(axis=1) < args.tol
            jump = np.abs(ep.actions[1:] - ep.actions[:-1]).max(axis=1) > args.jump
            k = int((same & jump).sum())
            hits, flagged, steps = hits + k, flagged + bool(k), steps + n
        print(f"| {cell_key(agent, env)} | {flagged}/{len(episodes)} | {hits}/{steps} |")
    print()
    print(markdown_footer(collect()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
