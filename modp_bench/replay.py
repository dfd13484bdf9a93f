"""ManiSkill's ``replay_trajectory`` tool with the grid's robots and envs registered.

``python -m modp_bench.replay --traj-path data/demos/a5_e4.h5 [--use-env-states] [--save-traj] ...`` takes
exactly the options of ``python -m mani_skill.trajectory.replay_trajectory`` (see its ``--help``); the only
difference is that importing :mod:`modp_bench.grid.make` first registers ``ModpDrawer-v1``,
``ModpPushCube-v1``, ``ModpPlaceSphere-v1`` and the Fetch joint-range variants, which a plain ManiSkill
process does not know. Replayed files are written next to the input under ManiSkill's own suffixed name
(``<stem>.<obs_mode>.<control_mode>.<backend>.h5``); the demonstration itself is never modified.

The input is checked first, as every other command checks its input: a missing path, a folder, a file that is
not HDF5, an ``.h5`` without the ``.json`` ManiSkill reads beside it, or a JSON that is not UTF-8, not JSON or
lacks ``env_info.env_id``: one line naming the file (exit status 2 from ``modp-bench replay``).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

from .errors import BenchError
from .runtime import configure

FIELD = "--traj-path"


def check_trajectory(traj_path: str | Path) -> Path:
    """The ``.h5`` and its ``.json`` as ManiSkill's replay reads them, or a BenchError naming the bad file."""
    import h5py

    h5 = Path(traj_path)
    if not h5.exists():
        raise BenchError("no such file", h5, FIELD)
    if h5.is_dir():
        raise BenchError("is a folder, not a trajectory .h5 file", h5, FIELD)
    if h5.suffix != ".h5":
        raise BenchError("expected a ManiSkill trajectory file ending in .h5", h5, FIELD)
    try:
        is_h5 = h5py.is_hdf5(str(h5))
    except OSError as exc:
        raise BenchError(f"cannot read ({exc.strerror or exc})", h5, FIELD) from None
    if not is_h5:
        raise BenchError("not an HDF5 file (truncated, or not a trajectory)", h5, FIELD)
    try:
        with h5py.File(h5, "r"):
            pass
    except OSError as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise BenchError(f"cannot open as HDF5 ({first}); truncated or damaged?", h5, FIELD) from None
    meta_path = Path(str(h5).replace(".h5", ".json"))  # the name ManiSkill's replay derives
    if not meta_path.is_file():
        raise BenchError(f"no {meta_path.name} beside it (ManiSkill's replay needs the pair)", h5, FIELD)
    try:
        meta: Any = json.loads(meta_path.read_text(encoding="utf-8"))
    except UnicodeDecodeError as exc:
        raise BenchError(f"not UTF-8 text (byte {exc.start}: {exc.reason})", meta_path) from None
    except (OSError, ValueError, RecursionError) as exc:
        raise BenchError(f"unreadable JSON ({type(exc).__name__}: {exc})", meta_path) from None
    env_info = meta.get("env_info") if isinstance(meta, dict) else None
    if not isinstance(env_info, dict) or not isinstance(env_info.get("env_id"), str):
        raise BenchError("missing env_info.env_id (not a ManiSkill trajectory JSON)", meta_path, "env_info")
    if not isinstance(meta.get("episodes"), list):
        raise BenchError("missing the list of episodes", meta_path, "episodes")
    return h5


def _traj_arg(argv: list[str]) -> str | None:
    """The value of ``--traj-path`` in ``argv`` as tyro would read it, found without importing ManiSkill."""
    for i, arg in enumerate(argv):
        for name in ("--traj-path", "--traj_path"):
            if arg == name and i + 1 < len(argv):
                return argv[i + 1]
            if arg.startswith(name + "="):
                return arg.split("=", 1)[1]
    return None


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else list(argv)
    early = _traj_arg(argv)
    if early is not None and not {"-h", "--help"} & set(argv):
        check_trajectory(early)  # before the slow ManiSkill import
    configure()
    from mani_skill.trajectory import replay_trajectory as rt

    args = rt.parse_args(argv)
    check_trajectory(args.traj_path)

    import modp_bench.grid.make  # noqa: F401  (registers the grid's agents and envs)

    rt.main(args)


if __name__ == "__main__":
    import multiprocessing as mp

    mp.set_start_method("spawn")  # as ManiSkill's own entry point
    try:
        main()
    except BenchError as exc:
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(2)
