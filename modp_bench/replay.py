"""ManiSkill's ``replay_trajectory`` tool with the grid's robots and envs registered.

``python -m modp_bench.replay --traj-path data/demos/a5_e4.h5 [--use-env-states] [--save-traj] ...`` takes
exactly the options of ``python -m mani_skill.trajectory.replay_trajectory`` (see its ``--help``); the only
difference is that importing :mod:`modp_bench.grid.make` first registers ``ModpDrawer-v1``,
``ModpPushCube-v1``, ``ModpPlaceSphere-v1`` and the Fetch joint-range variants, which a plain ManiSkill
process does not know. Replayed files are written next to the input under ManiSkill's own suffixed name
(``<stem>.<obs_mode>.<control_mode>.<backend>.h5``); the demonstration itself is never modified.
"""

from __future__ import annotations

import sys

from .runtime import configure


def main(argv: list[str] | None = None) -> None:
    configure()
    from mani_skill.trajectory import replay_trajectory as rt

    import modp_bench.grid.make  # noqa: F401  (registers the grid's agents and envs)

    rt.main(rt.parse_args(sys.argv[1:] if argv is None else argv))


if __name__ == "__main__":
    import multiprocessing as mp

    mp.set_start_method("spawn")  # as ManiSkill's own entry point
    main()
