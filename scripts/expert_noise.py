"""The expert's success when Gaussian noise is added to its arm action every step: how much unbiased error a cell's
expert tolerates (docs/training.md, "What limits a2:e4").

    python scripts/expert_noise.py --cells a1:e4,a2:e4 [--sigma 0.05,0.1] [--episodes 30] [--seeds selection]

The noise (standard deviation ``sigma`` in the normalised action, the same for the six arm numbers, clipped to
the action bounds) is drawn from numpy default_rng(0) per cell and sigma.
"""

from __future__ import annotations

import argparse

import numpy as np

from modp_bench.experts import Expert, expert_for, run_episode
from modp_bench.grid.config import load_grid
from modp_bench.grid.make import make_cell_env
from modp_bench.provenance import collect, markdown_footer
from modp_bench.seeds import eval_seeds

ARM = 6  # the arm's delta-pose numbers lead every action of the grid's control mode


class NoisyExpert(Expert):
    """``expert`` with Gaussian noise of standard deviation ``sigma`` added to its arm action every step."""

    def __init__(self, expert: Expert, sigma: float, rng: np.random.Generator) -> None:
        self.expert, self.sigma, self.rng = expert, sigma, rng

    def reset(self, env, seed: int | None = None) -> None:
        self.expert.reset(env, seed)

    def act(self, env, obs=None) -> np.ndarray:
        action = np.asarray(self.expert.act(env, obs), dtype=np.float32).copy()
        action[:ARM] = np.clip(action[:ARM] + self.rng.normal(0.0, self.sigma, ARM), -1.0, 1.0)
        return action


def noisy_successes(env, expert: Expert, seeds: range, sigma: float) -> int:
    """success_once over ``seeds``; each episode runs to the time limit, so every episode draws the same amount
    of noise whatever the outcome."""
    noisy = NoisyExpert(expert, sigma, np.random.default_rng(0))
    return sum(run_episode(env, noisy, seed, stop_at_success=False).success for seed in seeds)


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
        row = [noisy_successes(env, expert, seeds, s) for s in sigmas]
        print(f"| {agent}:{env_id} | " + " | ".join(f"{k}/{args.episodes}" for k in row) + " |", flush=True)
        env.close()
    print(markdown_footer(collect()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
