"""The trajectory store: one ManiSkill RecordEpisode HDF5 + JSON pair per grid cell (docs/architecture.md).

``<demos>/<agent>_<env>.h5`` holds ``traj_<i>`` groups (``obs`` as the nested ``state_dict``, ``actions``,
``terminated``, ``truncated``, ``success``, ``env_states``, ``rewards``) exactly as ManiSkill's
:class:`~mani_skill.utils.wrappers.record.RecordEpisode` writes them, so ManiSkill's ``replay_trajectory``
replays them (``python -m modp_bench.replay --traj-path <file>.h5``). The JSON is RecordEpisode's
(``env_info``, ``episodes[*].episode_seed`` / ``reset_kwargs`` / ``control_mode``) plus a ``modp`` block
written last by ``modp-bench collect``: the cell, its hash, how many seeds were tried and discarded, timing,
provenance and ``complete: true``. A file pair without that block, with ``complete`` false, made for another
definition of the cell (:func:`cell_hash`: robot, joint limits, env id and kwargs, episode limit, control
mode), or whose HDF5 disagrees with its JSON is refused with a :class:`~modp_bench.errors.BenchError` naming
the file and the field.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import BenchError
from ..grid.config import Grid, cell_key, load_grid

#: Version of the ``modp`` block; bump when the layout changes.
FORMAT = 1


@dataclass
class Episode:
    """One demonstration of a cell, observations aligned with actions (the final observation is dropped).

    ``agent_obs [T, da]`` / ``env_obs [T, de]`` follow :func:`modp_bench.grid.make.split_obs` or the
    interface the episodes were loaded with; ``actions [T, A]`` are the raw ``pd_ee_delta_pose`` actions.
    """

    agent_obs: np.ndarray
    env_obs: np.ndarray
    actions: np.ndarray
    seed: int
    success: bool


@dataclass(frozen=True)
class CellPaths:
    """Where a cell's files live: the final pair, the commit's temporary pair and the partial folder."""

    h5: Path
    json: Path
    tmp_h5: Path
    tmp_json: Path
    partial: Path


def _env_defaults(env_id: str) -> dict[str, Any]:
    """The scalar keyword defaults of a registered env class (e.g. ModpPushCube-v1's ``fetch_workspace_dx``):
    parameters that shape the episodes without appearing in the grid YAML."""
    import inspect

    from mani_skill.utils.registration import REGISTERED_ENVS

    from ..grid import make  # noqa: F401  (registers the grid's envs)

    spec = REGISTERED_ENVS.get(env_id)
    if spec is None:
        return {}
    params = inspect.signature(spec.cls.__init__).parameters.values()
    return {
        p.name: p.default
        for p in params
        if p.default is not inspect.Parameter.empty and isinstance(p.default, (bool, int, float, str, type(None)))
    }


def cell_hash(grid: Grid, agent: str, env: str) -> str:
    """A short hash of everything that shapes a cell's episodes: control mode, sim backend, the agent's robot
    and joint limits, the env id, its kwargs, its class's keyword defaults and the episode limit. Descriptions and
    the *other* cells are left out, so editing one cell of the grid does not invalidate the demonstrations of
    the others."""
    a, e = grid.check_agent(agent), grid.check_env(env)
    payload = {
        "control_mode": grid.control_mode,
        "sim_backend": grid.sim_backend,
        "agent": {"robot_uid": a.robot_uid, "base_uid": a.base_uid, "joint_limits": a.joint_limits},
        "env": {
            "env_id": e.env_id,
            "max_episode_steps": e.max_episode_steps,
            "kwargs": e.kwargs,
            "defaults": _env_defaults(e.env_id),
        },
    }
    return hashlib.sha256(json.dumps(payload, sort_keys=True, default=list).encode()).hexdigest()[:12]


def cell_stem(agent: str, env: str) -> str:
    return f"{agent}_{env}"


def cell_paths(demos_dir: str | Path, agent: str, env: str) -> CellPaths:
    d = Path(demos_dir)
    stem = cell_stem(agent, env)
    return CellPaths(
        h5=d / f"{stem}.h5",
        json=d / f"{stem}.json",
        tmp_h5=d / f"{stem}.tmp.h5",
        tmp_json=d / f"{stem}.tmp.json",
        partial=d / f"{stem}.partial",
    )


def collect_command(agent: str, env: str, demos_dir: str | Path) -> str:
    """The command that (re)creates a cell's demonstrations."""
    cmd = f"modp-bench collect --cells {cell_key(agent, env)}"
    if Path(demos_dir) != Path("data/demos"):
        cmd += f" --out {demos_dir}"
    return cmd


def _load_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise BenchError(f"cannot read ({exc.strerror})", path) from None
    except UnicodeDecodeError as exc:
        raise BenchError(f"not UTF-8 text (byte {exc.start}: {exc.reason}); a foreign or damaged file?", path) from None
    except json.JSONDecodeError as exc:
        raise BenchError(f"malformed JSON (line {exc.lineno}: {exc.msg}); truncated?", path) from None


def _get(d: Any, dotted: str, file: Path) -> Any:
    cur = d
    for part in dotted.split("."):
        if not isinstance(cur, dict) or part not in cur:
            raise BenchError("missing (not a modp-bench trajectory file?)", file, dotted)
        cur = cur[part]
    return cur


def check_meta(meta: Any, json_path: Path, grid: Grid, agent: str, env: str) -> dict:
    """Validate a cell's JSON against the grid; returns it. Every mismatch names the JSON field."""
    a = grid.check_agent(agent)
    e = grid.check_env(env)
    again = collect_command(agent, env, json_path.parent)
    if not isinstance(meta, dict):
        raise BenchError("top level must be an object", json_path)
    env_id = _get(meta, "env_info.env_id", json_path)
    if env_id != e.env_id:
        raise BenchError(f"is {env_id!r}, cell {cell_key(agent, env)} is {e.env_id!r}", json_path, "env_info.env_id")
    kwargs = _get(meta, "env_info.env_kwargs", json_path)
    if not isinstance(kwargs, dict):
        raise BenchError("expected an object", json_path, "env_info.env_kwargs")
    for key, want in (("robot_uids", a.robot_uid), ("control_mode", grid.control_mode)):
        if kwargs.get(key) != want:
            raise BenchError(
                f"is {kwargs.get(key)!r}, the grid needs {want!r}", json_path, f"env_info.env_kwargs.{key}"
            )
    modp = meta.get("modp")
    if not isinstance(modp, dict):
        raise BenchError("no 'modp' block: not written by modp-bench collect", json_path, "modp")
    if modp.get("format") != FORMAT:
        raise BenchError(
            f"format {modp.get('format')!r}, this version reads {FORMAT}; run: {again}", json_path, "modp.format"
        )
    if modp.get("cell") != cell_key(agent, env):
        raise BenchError(f"is {modp.get('cell')!r}, expected {cell_key(agent, env)!r}", json_path, "modp.cell")
    if modp.get("complete") is not True:
        raise BenchError(f"collection not complete; run: {again}", json_path, "modp.complete")
    if modp.get("cell_hash") != cell_hash(grid, agent, env):
        raise BenchError(
            f"collected for another definition of cell {cell_key(agent, env)} (hash {modp.get('cell_hash')!r}, "
            f"the grid's is {cell_hash(grid, agent, env)!r}); move the file away and run: {again}",
            json_path,
            "modp.cell_hash",
        )
    episodes = meta.get("episodes")
    if not isinstance(episodes, list) or not episodes:
        raise BenchError("expected a non-empty list", json_path, "episodes")
    if len(episodes) != modp.get("episodes"):
        raise BenchError(f"{len(episodes)} entries, modp.episodes says {modp.get('episodes')}", json_path, "episodes")
    for i, ep in enumerate(episodes):
        where = f"episodes[{i}]"
        if not isinstance(ep, dict):
            raise BenchError("expected an object", json_path, where)
        if ep.get("control_mode") != grid.control_mode:
            raise BenchError(
                f"is {ep.get('control_mode')!r}, the grid needs {grid.control_mode!r}",
                json_path,
                f"{where}.control_mode",
            )
        for key, typ in (("episode_id", int), ("episode_seed", int), ("elapsed_steps", int)):
            if not isinstance(ep.get(key), typ) or isinstance(ep.get(key), bool):
                raise BenchError(f"expected {typ.__name__}", json_path, f"{where}.{key}")
        if ep.get("success") is not True:
            raise BenchError("a demonstration must be successful", json_path, f"{where}.success")
    return meta


def _leaves(group: Any, prefix: str = "") -> list[tuple[str, Any]]:
    """``(path, dataset)`` of every dataset under an h5py group, in stored (insertion) order."""
    import h5py

    out = []
    for key in group.keys():
        item = group[key]
        path = f"{prefix}/{key}" if prefix else key
        out += _leaves(item, path) if isinstance(item, h5py.Group) else [(path, item)]
    return out


def _rows(x: np.ndarray) -> np.ndarray:
    """A per-step array ``[T, ...]`` as float32 ``[T, d]`` (scalars per step become one column)."""
    return np.asarray(x, dtype=np.float32).reshape(x.shape[0], -1)


def split_obs_arrays(obs: dict[str, dict[str, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """The trajectory form of :func:`modp_bench.grid.make.split_obs`: ``[T, ...]`` arrays per key in,
    ``(agent [T, da], env [T, de])`` out, with the same key order and agent/env assignment."""
    from ..grid.make import AGENT_EXTRA_KEYS

    agent = [_rows(v) for v in obs["agent"].values()]
    extra = obs.get("extra", {})
    agent += [_rows(extra[k]) for k in AGENT_EXTRA_KEYS if k in extra]
    env = [_rows(v) for k, v in extra.items() if k not in AGENT_EXTRA_KEYS]
    t = next(iter(obs["agent"].values())).shape[0]
    empty = np.zeros((t, 0), np.float32)
    return (np.concatenate(agent, axis=1) if agent else empty, np.concatenate(env, axis=1) if env else empty)


def _read_obs(group: Any) -> dict[str, dict[str, np.ndarray]]:
    out: dict[str, dict[str, np.ndarray]] = {}
    for part in group.keys():
        out[part] = {k: np.asarray(group[part][k][()]) for k in group[part].keys()}
    return out


def read_cell_meta(demos_dir: str | Path, agent: str, env: str, grid: Grid | None = None) -> dict:
    """The validated JSON of a complete cell; a BenchError (with the collect command) if there is none."""
    grid = grid or load_grid()
    paths = cell_paths(demos_dir, agent, env)
    if not paths.json.exists() or not paths.h5.exists():
        missing = paths.json if not paths.json.exists() else paths.h5
        raise BenchError(
            f"no demonstrations for cell {cell_key(agent, env)}; run: {collect_command(agent, env, demos_dir)}",
            missing,
        )
    return check_meta(_load_json(paths.json), paths.json, grid, agent, env)


def demos_fingerprint(episodes: dict[tuple[str, str], list[Episode]]) -> str:
    """SHA-256 of the demonstrations a run trains on: per cell (sorted), its key and each episode's seed and raw
    actions. Two collections of the same cells differ here when the simulator gave them different trajectories."""
    h = hashlib.sha256()
    for agent, env in sorted(episodes):
        h.update(cell_key(agent, env).encode())
        for ep in episodes[(agent, env)]:
            h.update(np.int64(ep.seed).tobytes())
            h.update(np.ascontiguousarray(ep.actions, dtype=np.float32).tobytes())
    return h.hexdigest()


def cell_fingerprints(episodes: dict[tuple[str, str], list[Episode]]) -> dict[str, str]:
    """Per cell key, the first 16 hex digits of its :func:`demos_fingerprint`: what a run's metrics.json records
    as ``provenance.demos``, so runs that share a cell can be checked for sharing its demonstrations."""
    return {cell_key(*c): demos_fingerprint({c: episodes[c]})[:16] for c in sorted(episodes)}


def load_cell_episodes(
    demos_dir: str | Path, agent: str, env: str, grid: Grid | None = None, interface: Any = None
) -> list[Episode]:
    """All demonstrations of cell ``(agent, env)`` from ``demos_dir`` as :class:`Episode` objects, the
    observation split by ``interface`` (:mod:`modp_bench.interface`; default: :func:`split_obs_arrays`).

    Missing file -> BenchError naming it and the ``modp-bench collect --cells a:e`` command; truncated or
    foreign file -> BenchError naming the file and the field.
    """
    import h5py

    grid = grid or load_grid()
    meta = read_cell_meta(demos_dir, agent, env, grid)
    paths = cell_paths(demos_dir, agent, env)
    try:
        f = h5py.File(paths.h5, "r")
    except OSError as exc:
        raise BenchError(f"cannot read HDF5 ({exc}); truncated or not HDF5", paths.h5) from None
    episodes: list[Episode] = []
    with f:
        if len(f.keys()) != len(meta["episodes"]):
            raise BenchError(
                f"{len(f.keys())} trajectories, {paths.json.name} lists {len(meta['episodes'])}", paths.h5, "traj_*"
            )
        for ep in meta["episodes"]:
            name = f"traj_{ep['episode_id']}"
            if name not in f:
                raise BenchError(f"listed in {paths.json.name} but missing", paths.h5, name)
            try:
                g = f[name]
                actions = np.asarray(g["actions"][()], dtype=np.float32)
                obs = _read_obs(g["obs"])
                success = np.asarray(g["success"][()], dtype=bool)
            except (KeyError, OSError) as exc:
                raise BenchError(f"unreadable ({exc})", paths.h5, name) from None
            t = int(ep["elapsed_steps"])
            if actions.ndim != 2 or actions.shape[0] != t:
                raise BenchError(f"shape {actions.shape}, expected [{t}, A]", paths.h5, f"{name}/actions")
            for part, leaves in obs.items():
                for key, arr in leaves.items():
                    if arr.shape[0] != t + 1:
                        raise BenchError(f"{arr.shape[0]} rows, expected {t + 1}", paths.h5, f"{name}/obs/{part}/{key}")
            if "agent" not in obs:
                raise BenchError("missing", paths.h5, f"{name}/obs/agent")
            if interface is None:
                agent_obs, env_obs = split_obs_arrays(obs)
            else:
                agent_obs, env_obs = interface.encode_obs(obs, agent, env)
            episodes.append(
                Episode(
                    agent_obs=agent_obs[:-1],
                    env_obs=env_obs[:-1],
                    actions=actions,
                    seed=int(ep["episode_seed"]),
                    success=bool(success.any()),
                )
            )
    return episodes
