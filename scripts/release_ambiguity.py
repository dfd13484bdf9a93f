"""How often a demonstration releases the gripper at an observation (under an interface) that is nearly the one
of the step before, which kept it closed: a phase change the policies cannot see (docs/training.md).

    python scripts/release_ambiguity.py [--demos data/demos] [--cells a1:e5,a5:e5] [--interface shared] [--tol 0.002]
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
    parser.add_argument("--cells", default="*:e5")
    parser.add_argument("--interface", default="shared")
    parser.add_argument("--tol", type=float, default=0.002, help="max |difference| of the two observations")
    args = parser.parse_args(argv)
    grid = load_grid()
    iface = get_interface(args.interface, grid, "--interface")
    print(f"| cell | demonstrations | releases | releases within {args.tol} of the step before |")
    print("|---|---:|---:|---:|")
    for agent, env in grid.parse_cells(args.cells):
        episodes = load_cell_episodes(args.demos, agent, env, grid, iface)
        releases = ambiguous = 0
        for ep in episodes:
            obs = np.concatenate([ep.agent_obs, ep.env_obs], axis=1)
            opened = ep.actions[:, 6] > 0  # the gripper entry, +1 open under the shared interface
            steps = [t for t in range(1, len(opened)) if opened[t] and not opened[t - 1]]
            if steps:
                releases += 1
                ambiguous += bool(np.abs(obs[steps[-1]] - obs[steps[-1] - 1]).max() < args.tol)
        print(f"| {cell_key(agent, env)} | {len(episodes)} | {releases} | {ambiguous} |")
    print()
    print(markdown_footer(collect()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
