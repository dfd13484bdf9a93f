"""Per episode of one cell: where the object starts relative to the arm's root, whether a finished run's policy
and the expert succeed, and in how many steps the TCP moved against its command with arm joints at their
limits: the joint-limit traps of the narrowed Fetch variants (docs/training.md, "What limits a2:e4").

    python scripts/joint_limit_trace.py RUN_DIR --cell a2:e4 [--episodes 30] [--seeds selection]
"""

from __future__ import annotations

import numpy as np
from cell_replay import open_cell, parser

from modp_bench.experts.base import pose_of, quat2mat
from modp_bench.experts.core import flag
from modp_bench.provenance import collect, markdown_footer
from modp_bench.seeds import eval_seeds

AT_LIMIT = 0.01  # rad: a joint this close to a bound counts as at it


def arm_at_limits(env) -> list[str]:
    """Names of the arm joints (the EE controller's) within AT_LIMIT of a bound."""
    u = env.unwrapped
    ctrl = u.agent.controller.controllers["arm"]
    idx = ctrl.active_joint_indices.cpu().numpy()
    q = u.agent.robot.get_qpos()[0].cpu().numpy()[idx]
    lim = u.agent.robot.get_qlimits()[0].cpu().numpy()[idx]
    names = [j.name for j in ctrl.joints]
    near = (q - lim[:, 0] < AT_LIMIT) | (lim[:, 1] - q < AT_LIMIT)
    return [n.removesuffix("_joint") for n, hit in zip(names, near, strict=True) if hit]


def step_against(env, action) -> tuple[object, dict, bool]:
    """Step ``env`` with ``action``: (obs, info, whether the TCP moved against the commanded translation). "Against":
    the TCP's displacement has a negative dot product with the commanded translation (root frame; Fetch's base
    stands still in these envs) while that command is at least half of the action bound: the controller cannot
    follow, the arm folds another way."""
    u = env.unwrapped
    root_link = u.agent.controller.controllers["arm"].root_link
    before = u.agent.tcp.pose.p[0].cpu().numpy()
    obs, _, _, _, info = env.step(action)
    moved = u.agent.tcp.pose.p[0].cpu().numpy() - before
    cmd = quat2mat(pose_of(root_link)[1]) @ np.asarray(action[:3], dtype=np.float64)
    return obs, info, bool(np.linalg.norm(cmd) >= 0.5 and float(np.dot(moved, cmd)) < 0)


def episode(env, actor, seed: int, steps: int) -> tuple[np.ndarray, bool, int, set[str]]:
    """(the object's start position minus the arm root's, success_once, steps in which the TCP moved against the
    commanded translation (``step_against``), the arm joints at a limit in those steps)."""
    obs, _ = env.reset(seed=seed)
    actor.reset(env, seed)
    u = env.unwrapped
    root_link = u.agent.controller.controllers["arm"].root_link
    start = pose_of(u.obj)[0] - pose_of(root_link)[0]
    once, against, joints = False, 0, set()
    for _ in range(steps):
        obs, info, moved_against = step_against(env, actor.act(env, obs))
        if moved_against:
            against += 1
            joints |= set(arm_at_limits(env))
        once = once or flag(info["success"])
    return start, once, against, joints


def main(argv: list[str] | None = None) -> int:
    args = parser(__doc__).parse_args(argv)
    cell = open_cell(args.run, args.cell)
    env, steps = cell.env, cell.steps
    actors = {"policy": cell.policy, "expert": cell.expert}
    print(f"`{args.cell}`, {args.seeds} seeds, policy of {args.run}. *Against*: steps in which the TCP moved")
    print("against a commanded translation of at least half the action bound, and the arm joints within")
    print(f"{AT_LIMIT} rad of a bound in those steps.")
    print()
    header = ["seed", "object − arm root, x, y (m)"] + ["policy", "against", "joints at a limit"]
    header += ["expert", "against", "joints at a limit"]
    print("| " + " | ".join(header) + " |")
    print("|---:|---|---|---:|---|---|---:|---|")
    totals = {"policy": [0, 0], "expert": [0, 0]}
    for seed in eval_seeds(args.episodes, args.seeds):
        row = [str(seed), ""]
        for name, actor in actors.items():
            start, once, against, joints = episode(env, actor, seed, steps)
            row[1] = f"{start[0]:.3f}, {start[1]:.3f}"  # the same start for both actors: the same seed
            totals[name][0] += int(once)
            totals[name][1] += int(against > 0)
            row += ["success" if once else "**fail**", str(against), ", ".join(sorted(joints)) or "-"]
        print("| " + " | ".join(row) + " |")
    n = args.episodes
    print()
    for name, (ok, trapped) in totals.items():
        print(f"- {name}: success_once {ok}/{n}; episodes with a step against the command {trapped}/{n}.")
    print(markdown_footer(collect()))
    env.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
