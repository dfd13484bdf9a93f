"""Hand a failing episode from a finished run's policy to the expert after K steps: does the expert still succeed
from the state the policy left? Tells where a policy's failure becomes a dead end (docs/training.md, "What limits
a2:e4").

    python scripts/handover.py RUN_DIR --cell a2:e4 [--episodes 30] [--seeds selection] [--at 3,6,10,15,30,50]

For each episode in which the policy fails, the episode is replayed with the policy for its first K steps and the
expert (reset on that state, its phases from the start) for the rest of the time limit; the table marks whether
each hand-over succeeds. The policy is deterministic and every replay starts from the same reset, so its first K
steps follow the failed episode's up to numerical detail (the CPU scene is reused across resets); near a dead end
that detail can decide a hand-over, so a K close to it is worth running more than once.
"""

from __future__ import annotations

from cell_replay import open_cell, parser

from modp_bench.experts.core import flag
from modp_bench.provenance import collect, markdown_footer
from modp_bench.seeds import eval_seeds


def rollout(env, policy, expert, seed: int, steps: int, hand_at: int) -> bool:
    """success_once of an episode run by ``policy`` for ``hand_at`` steps and by ``expert`` afterwards."""
    obs, _ = env.reset(seed=seed)
    policy.reset(env, seed)
    once = False
    for t in range(steps):
        if t == hand_at:
            expert.reset(env, seed)
        action = policy.act(env, obs) if t < hand_at else expert.act(env, obs)
        obs, _, _, _, info = env.step(action)
        once = once or flag(info["success"])
    return once


def main(argv: list[str] | None = None) -> int:
    ap = parser(__doc__)
    ap.add_argument("--at", default="3,6,10,15,30,50", help="hand-over steps, comma-separated")
    args = ap.parse_args(argv)
    try:
        hand_at = [int(k) for k in args.at.split(",")]
    except ValueError:
        raise SystemExit(f"--at: steps must be integers, comma-separated (got {args.at!r})") from None
    cell = open_cell(args.run, args.cell)
    env, policy, expert, steps = cell.env, cell.policy, cell.expert, cell.steps
    if any(k < 0 or k >= steps for k in hand_at):
        raise SystemExit(f"--at: every step must lie in 0..{steps - 1}")
    print(f"`{args.cell}`, {args.seeds} seeds, policy of {args.run}: the episodes the policy fails, handed to the")
    print("expert after K policy steps (S: the expert then succeeds).")
    print()
    print("| seed | " + " | ".join(f"K = {k}" for k in hand_at) + " |")
    print("|---:|" + "---|" * len(hand_at))
    failed, rescued = 0, [0] * len(hand_at)
    for seed in eval_seeds(args.episodes, args.seeds):
        if rollout(env, policy, expert, seed, steps, steps):
            continue
        failed += 1
        row = [rollout(env, policy, expert, seed, steps, k) for k in hand_at]
        rescued = [r + int(ok) for r, ok in zip(rescued, row, strict=True)]
        print(f"| {seed} | " + " | ".join("S" if ok else "-" for ok in row) + " |")
    print()
    print(f"- policy fails {failed}/{args.episodes}; the expert succeeds after K steps in: ", end="")
    print(", ".join(f"K = {k}: {r}/{failed}" for k, r in zip(hand_at, rescued, strict=True)) + ".")
    print(markdown_footer(collect()))
    env.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
