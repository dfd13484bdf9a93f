"""The expert's success when Gaussian noise is added to its arm action every step: how much unbiased error a cell's
expert tolerates (docs/training.md, "What limits a2:e4").

    python scripts/expert_noise.py --cells a1:e4,a2:e4 [--sigma 0.05,0.1] [--episodes 30] [--seeds selection]

The noise (standard deviation ``sigma`` in the normalised action, the same for the six arm numbers, clipped to
the action bounds) is drawn from numpy default_rng(0) per cell and sigma.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from modp_bench.experts import expert_for
from modp_bench.grid.config import load_grid
from modp_bench.grid.make import make_cell_env
from modp_bench.provenance import collect, markdown_footer
from modp_bench.seeds import eval_seeds

ARM = 6  # the arm's delta-pose numbers lead every action of the grid's control mode


def noisy_successes(env, expert, seeds: range, steps: int, sigma: float) -> int:
    rng = np.random.default_rng(0)
    ok = 0
    for seed in seeds:
        obs, _ = env.reset(seed=seed)
        expert.reset(env, seed)
        once = False
        for _ in range(steps):
            action = np.asarray(expert.act(env, obs), dtype=np.float32).copy()
            action[:ARM] = np.clip(action[:ARM] + rng.normal(0.0, sigma, ARM), -1.0, 1.0)
            obs, _, _, _, info = env.step(action)
            once = once or bool(np.asarray(info["success"]).reshape(-1)[0])
        ok += int(once)
    return ok


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cells", required=True)
    ap.add_argument("--sigma", default="0,0.05,0.1", help="noise levels, comma-separated")
    ap.add_argument("--episodes", type=int, default=30)
    ap.add_argument("--seeds", default="selection", help="evaluation | selection")
    args = ap.parse_args(argv)
    sigmas = [float(s) for s in args.sigma.split(",")]
    grid = load_grid()
    cells = grid.parse_cells(args.cells)
    seeds = eval_seeds(args.episodes, args.seeds)
    print(f"Expert success_once with Gaussian noise on the arm action, {args.seeds} seeds, {args.episodes} episodes.")
    print()
    print("| cell | " + " | ".join(f"sigma {s:g}" for s in sigmas) + " |")
    print("|---|" + "---:|" * len(sigmas))
    for agent, env_id in cells:
        env = make_cell_env(grid, agent, env_id)
        expert = expert_for(grid, agent, env_id)
        steps = grid.envs[env_id].max_episode_steps
        row = [noisy_successes(env, expert, seeds, steps, s) for s in sigmas]
        print(f"| {agent}:{env_id} | " + " | ".join(f"{k}/{args.episodes}" for k in row) + " |", flush=True)
        env.close()
    print(markdown_footer(collect("python " + " ".join([Path(sys.argv[0]).as_posix(), *sys.argv[1:]]))))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
