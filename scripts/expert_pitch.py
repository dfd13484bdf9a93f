"""Fetch's expert under other hand-pitch schedules: success and how often the narrowed arms' joints meet their
limits (docs/experts.md, "Fetch at the table").

    python scripts/expert_pitch.py --cells a1:e4,a2:e4,a3:e4 --pitch 0.85,60,1.0,35 --pitch 0.85,70,1.1,35
        [--episodes 30] [--seeds selection]

A schedule is ``near_m,near_deg,far_m,far_deg`` (``Expert.mobile_pitch``); without ``--pitch`` the expert's own
is measured. Per cell and schedule: success_once, the episodes and steps with an arm joint within 0.01 rad of a
bound, the episodes with a step in which the TCP moved against a commanded translation of at least half the
action bound (scripts/joint_limit_trace.py), and the horizontal distances from the arm's root to the object's
start in the failed episodes. Episodes stop at the first success, as in collection.
"""

from __future__ import annotations

import argparse

import numpy as np
from joint_limit_trace import arm_at_limits, step_against

from modp_bench.errors import BenchError
from modp_bench.experts import expert_for
from modp_bench.experts.base import pose_of
from modp_bench.experts.core import flag, quiet_maniskill
from modp_bench.grid.config import load_grid
from modp_bench.grid.make import make_cell_env
from modp_bench.provenance import collect, markdown_footer
from modp_bench.seeds import eval_seeds


def schedule(text: str) -> tuple[float, float, float, float]:
    try:
        near_m, near_deg, far_m, far_deg = (float(v) for v in text.split(","))
    except ValueError:
        raise SystemExit(f"error: --pitch {text!r}: four numbers near_m,near_deg,far_m,far_deg") from None
    if not near_m < far_m:
        raise SystemExit(f"error: --pitch {text!r}: near_m must be below far_m")
    return near_m, near_deg, far_m, far_deg


def episode(env, expert, seed: int, steps: int) -> tuple[bool, int, int, float]:
    """(success_once, steps with an arm joint at a limit, steps against the command, start distance in m)."""
    obs, _ = env.reset(seed=seed)
    expert.reset(env, seed)
    u = env.unwrapped
    root = u.agent.controller.controllers["arm"].root_link
    dist = float(np.linalg.norm((pose_of(u.obj)[0] - pose_of(root)[0])[:2]))
    at_limit = against = 0
    for _ in range(steps):
        obs, info, moved_against = step_against(env, expert.act(env, obs))
        at_limit += bool(arm_at_limits(env))
        against += moved_against
        if flag(info["success"]):
            return True, at_limit, against, dist
    return False, at_limit, against, dist


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cells", required=True, help="Fetch cells (a1..a3) of one expert family")
    ap.add_argument("--pitch", action="append", type=schedule, default=[], help="near_m,near_deg,far_m,far_deg")
    ap.add_argument("--episodes", type=int, default=30)
    ap.add_argument("--seeds", default="selection", help="evaluation | selection")
    args = ap.parse_args(argv)
    quiet_maniskill()
    grid = load_grid()
    try:
        cells = grid.parse_cells(args.cells)
        experts = {cell: expert_for(grid, *cell) for cell in cells}
    except BenchError as exc:
        raise SystemExit(f"error: {exc}") from None
    for (agent, env_id), expert in experts.items():
        if expert.mobile_pitch is None or grid.agents[agent].family != "fetch":
            raise SystemExit(f"error: --cells {agent}:{env_id}: not a Fetch cell with a pitch schedule")
    print(f"Expert episodes on {args.episodes} {args.seeds} seeds; a joint is at a limit within 0.01 rad of a bound.")
    print()
    print("| cell | pitch schedule (near m, deg, far m, deg) | success_once | episodes at a limit | steps at a limit |")
    print("|---|---|---:|---:|---:|")
    rows = []
    for (agent, env_id), expert in experts.items():
        env = make_cell_env(grid, agent, env_id)
        steps = grid.envs[env_id].max_episode_steps
        for sched in args.pitch or [expert.mobile_pitch]:
            expert.mobile_pitch = sched
            results = [episode(env, expert, seed, steps) for seed in eval_seeds(args.episodes, args.seeds)]
            ok = sum(r[0] for r in results)
            limit_eps = sum(r[1] > 0 for r in results)
            limit_steps = sum(r[1] for r in results)
            against_eps = sum(r[2] > 0 for r in results)
            fails = ", ".join(f"{r[3]:.3f}" for r in results if not r[0]) or "-"
            label = ", ".join(f"{v:g}" for v in sched)
            print(f"| {agent}:{env_id} | {label} | {ok}/{args.episodes} | {limit_eps} | {limit_steps} |", flush=True)
            rows.append((f"{agent}:{env_id}", label, against_eps, fails))
        env.close()
    print()
    print("| cell | pitch schedule | episodes with a step against the command | failed starts, m from the root |")
    print("|---|---|---:|---|")
    for cell, label, against_eps, fails in rows:
        print(f"| {cell} | {label} | {against_eps} | {fails} |")
    print(markdown_footer(collect()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
