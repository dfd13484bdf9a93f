"""Build the ManiSkill env of one grid cell and split its observation (docs/architecture.md, "Cells").

Importing this module registers the grid's robots (:mod:`.agents`) and envs (:mod:`.envs`).

The observation split follows the stems of HPT/MoDP (paper Sec. 3, Eq. 1-2): a stem per agent reads the
*agent part* (proprioception) and a stem per environment reads the *env part* (task state).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from ..errors import BenchError
from ..runtime import configure
from .config import Grid, cell_key, check_sim_backend

configure()

from mani_skill.utils.registration import REGISTERED_ENVS  # noqa: E402

from . import envs as _envs  # noqa: E402,F401  (registers the env ids)
from .agents import register_grid_agents  # noqa: E402

#: Keys of ``obs["extra"]`` that belong to the agent part.
AGENT_EXTRA_KEYS = ("tcp_pose",)

_DIMS: dict[tuple[str, str, str], dict[str, Any]] = {}


def make_cell_env(grid: Grid, agent: str, env: str, **kw: Any) -> gym.Env:
    """The gymnasium env of cell ``(agent, env)``: ``num_envs=1``, the grid's sim backend and control mode,
    ``obs_mode="state_dict"``, ``max_episode_steps`` and kwargs from the grid.

    ``kw`` overrides or extends the ``gym.make`` arguments (e.g. ``render_mode``, ``reward_mode``, or a task
    kwarg such as ``style``).
    """
    a = grid.check_agent(agent)
    e = grid.check_env(env)
    check_sim_backend(grid)
    register_grid_agents(grid)
    if e.env_id not in REGISTERED_ENVS:
        raise BenchError(f"{e.env_id!r} is not a registered ManiSkill env", grid.source, f"envs.{env}.env_id")
    args: dict[str, Any] = dict(
        robot_uids=a.robot_uid,
        num_envs=1,
        sim_backend=grid.sim_backend,
        control_mode=grid.control_mode,
        obs_mode="state_dict",
        max_episode_steps=e.max_episode_steps,
        render_mode=None,
    )
    args.update(e.kwargs)
    args.update(kw)
    try:
        return gym.make(e.env_id, **args)
    except AssertionError as exc:  # ManiSkill asserts the control mode against the robot's controllers
        text = str(exc).strip().splitlines()[0] if str(exc).strip() else "assertion failed"
        field = "control_mode" if "supported modes" in text else f"envs.{env}"
        raise BenchError(f"cannot build {e.env_id} with {a.robot_uid} ({text})", grid.source, field) from None
    except (TypeError, ValueError) as exc:  # an unknown or bad kwarg in the grid YAML
        raise BenchError(f"cannot build {e.env_id} ({exc})", grid.source, f"envs.{env}.kwargs") from None


def _flat(x: Any) -> np.ndarray:
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    x = np.asarray(x, dtype=np.float32)
    # num_envs=1: drop the batch axis; scalars (e.g. a bool flag) become one entry.
    if x.ndim >= 1 and x.shape[0] == 1:
        x = x[0]
    return x.reshape(-1)


def split_obs(obs: dict) -> tuple[np.ndarray, np.ndarray]:
    """``(agent_vec, env_vec)``, float32 1-D, from a ``state_dict`` observation of a ``num_envs=1`` env.

    agent part = ``obs["agent"]`` (qpos, qvel, in that order) + ``obs["extra"]["tcp_pose"]``;
    env part = every other entry of ``obs["extra"]``, flattened in the env's key order.
    """
    agent_parts = [_flat(v) for v in obs["agent"].values()]
    extra = obs.get("extra", {})
    agent_parts += [_flat(extra[k]) for k in AGENT_EXTRA_KEYS if k in extra]
    env_parts = [_flat(v) for k, v in extra.items() if k not in AGENT_EXTRA_KEYS]
    empty = np.zeros(0, np.float32)
    return (
        np.concatenate(agent_parts) if agent_parts else empty,
        np.concatenate(env_parts) if env_parts else empty,
    )


def obs_layout(obs: dict) -> dict[str, list[tuple[str, int]]]:
    """The (key, size) entries of each part, in :func:`split_obs` order: ``{"agent": [...], "env": [...]}``."""
    extra = obs.get("extra", {})
    agent = [(k, int(_flat(v).size)) for k, v in obs["agent"].items()]
    agent += [(k, int(_flat(extra[k]).size)) for k in AGENT_EXTRA_KEYS if k in extra]
    env = [(k, int(_flat(v).size)) for k, v in extra.items() if k not in AGENT_EXTRA_KEYS]
    return {"agent": agent, "env": env}


def measure_cell(env: gym.Env, obs: dict) -> dict[str, Any]:
    """Dims and observation layout of a built cell from one of its observations."""
    a_vec, e_vec = split_obs(obs)
    return {
        "agent_obs": int(a_vec.size),
        "env_obs": int(e_vec.size),
        "action": int(np.prod(env.action_space.shape)),
        "layout": obs_layout(obs),
    }


def cell_info(grid: Grid, agent: str, env: str) -> dict[str, Any]:
    """:func:`cell_dims` plus ``layout`` (see :func:`obs_layout`); builds the cell once per process."""
    key = (grid.hash(), agent, env)
    if key not in _DIMS:
        e = make_cell_env(grid, agent, env)
        try:
            obs, _ = e.reset(seed=0)
            _DIMS[key] = measure_cell(e, obs)
        finally:
            e.close()
    return {k: (dict(v) if isinstance(v, dict) else v) for k, v in _DIMS[key].items()}


def cell_dims(grid: Grid, agent: str, env: str) -> dict[str, int]:
    """``{"agent_obs", "env_obs", "action"}`` of a cell, measured by building it once (cached per process)."""
    info = cell_info(grid, agent, env)
    return {k: info[k] for k in ("agent_obs", "env_obs", "action")}


__all__ = [
    "AGENT_EXTRA_KEYS",
    "cell_dims",
    "cell_info",
    "cell_key",
    "make_cell_env",
    "measure_cell",
    "obs_layout",
    "split_obs",
]
