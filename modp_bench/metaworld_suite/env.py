"""MetaWorld environments for modp-bench: construction per seed, the agent/env observation split, and the
evaluation adapter (success at any step, 500-step cap, seeds from ``MW_EVAL_SEED_START``).

**Seeding.** MetaWorld ignores ``reset(seed=...)`` for the task configuration; an episode's seed goes through the
constructor. Each episode with seed ``s`` builds ``gym.make("Meta-World/goal_observable", env_name=task, seed=s)``:
the constructor draws that episode's object and goal positions from ``np.random.seed(s)`` and freezes them, so an
episode is a pure function of ``(task, s)``, independent of episode order (collection and evaluation can resume
and run in any order). ``Meta-World/MT1`` with ``seed=s`` would instead pre-sample 50 configurations and pick one
(about 1.3 s per construction here against 0.2 s), which gives no more than the goal-observable constructor.
The observation is MetaWorld's 39-dim state with the goal visible (MT1's ``partially_observable=False``).

**Observation split** (docs/metaworld.md). MetaWorld's state is
``[hand xyz (3), gripper opening (1), object 1 pos (3) + quat (4), object 2 pos (3) + quat (4)]`` for the
current frame (18), the same 18 for the previous frame, then the goal position (3). The agent part is what the
Sawyer knows about itself: hand xyz and gripper opening, current and previous frame (8). The env part is the rest:
both objects in both frames and the goal (31). Both sizes are the same for every task.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ..errors import BenchError
from ..seeds import MW_EVAL_SEED_START

AGENT_ID = "sawyer"
ENV_GYM_ID = "Meta-World/goal_observable"
OBS_DIM = 39
ACTION_DIM = 4
MAX_STEPS = 500
AGENT_INDEX = np.r_[0:4, 18:22]
ENV_INDEX = np.r_[4:18, 22:36, 36:39]
AGENT_OBS_DIM = len(AGENT_INDEX)  # 8
ENV_OBS_DIM = len(ENV_INDEX)  # 31

# MetaWorld's scripted policies warn that their gains exceed the action range (the env clips, and so do we).
_POLICY_WARNING = r"Constant\(s\) may be too high"


def split_obs(obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``obs [..., 39] -> (agent [..., 8], env [..., 31])`` as float32 (see the module docstring)."""
    obs = np.asarray(obs)
    if obs.shape[-1] != OBS_DIM:
        raise ValueError(f"expected a {OBS_DIM}-dim MetaWorld observation, got shape {obs.shape}")
    return obs[..., AGENT_INDEX].astype(np.float32), obs[..., ENV_INDEX].astype(np.float32)


def task_dims() -> dict[str, int]:
    """Sizes of one task's parts, as ``cell_dims`` gives for a grid cell."""
    return {"agent_obs": AGENT_OBS_DIM, "env_obs": ENV_OBS_DIM, "action": ACTION_DIM}


def make_task_env(task: str, seed: int):
    """The MetaWorld env of ``task`` (a v3 name) for the episode with ``seed`` (seeded through the constructor)."""
    import gymnasium as gym
    import metaworld  # noqa: F401  (registers the Meta-World/* ids)

    try:
        # MetaWorld's observations leave their declared Box (gymnasium's checker would warn on every step).
        return gym.make(ENV_GYM_ID, env_name=task, seed=int(seed), disable_env_checker=True)
    except KeyError:
        raise BenchError(f"task {task!r} is not in the installed MetaWorld", None, "--tasks") from None


def scripted_policy(task: str):
    """MetaWorld's scripted expert for ``task`` (``metaworld.policies.ENV_POLICY_MAP``)."""
    from metaworld.policies import ENV_POLICY_MAP

    if task not in ENV_POLICY_MAP:
        raise BenchError(f"task {task!r} has no scripted policy in metaworld.policies", None, "--tasks")
    return ENV_POLICY_MAP[task]()


@dataclass
class Rollout:
    """One episode: ``obs [T+1, 39]`` (the last is the observation after the final action), ``actions [T, 4]``
    (clipped to the env's [-1, 1] range, i.e. what the env applied), per-step ``success``."""

    task: str
    seed: int
    obs: np.ndarray
    actions: np.ndarray
    success: np.ndarray
    truncated: np.ndarray
    info: dict = field(default_factory=dict)

    @property
    def steps(self) -> int:
        return int(self.actions.shape[0])

    @property
    def success_once(self) -> bool:
        return bool(self.success.any())


def rollout(
    task: str,
    seed: int,
    act: Callable[[np.ndarray], np.ndarray],
    max_steps: int = MAX_STEPS,
    stop_on_success: bool = True,
) -> Rollout:
    """Run one episode of ``task`` with ``seed``; ``act(obs[39]) -> action[4]`` (e.g. a scripted policy)."""
    env = make_task_env(task, seed)
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=_POLICY_WARNING)
            obs, _ = env.reset()
            obs_l, act_l, succ_l, trunc_l = [obs.astype(np.float32)], [], [], []
            for _ in range(max_steps):
                a = np.clip(np.asarray(act(obs), dtype=np.float32), -1.0, 1.0)
                obs, _, terminated, truncated, info = env.step(a)
                ok = bool(info.get("success", 0.0) > 0)
                obs_l.append(obs.astype(np.float32))
                act_l.append(a)
                succ_l.append(ok)
                trunc_l.append(bool(truncated))
                if (ok and stop_on_success) or terminated or truncated:
                    break
    finally:
        env.close()
    return Rollout(
        task=task,
        seed=int(seed),
        obs=np.stack(obs_l),
        actions=np.stack(act_l).astype(np.float32),
        success=np.array(succ_l, dtype=bool),
        truncated=np.array(trunc_l, dtype=bool),
    )


# ---- evaluation ------------------------------------------------------------------------------------------------

BatchActor = Callable[[np.ndarray, np.ndarray], np.ndarray]
"""``(agent_obs [B, 8], env_obs [B, 31]) -> actions [B, 4]`` in the env's raw action units."""


def eval_seeds(episodes: int) -> list[int]:
    """Evaluation episode i of every task uses seed ``MW_EVAL_SEED_START + i`` (identical for every method)."""
    return [MW_EVAL_SEED_START + i for i in range(episodes)]


def evaluate_task(
    task: str,
    actor: BatchActor,
    episodes: int = 30,
    max_steps: int = MAX_STEPS,
    on_step: Callable[[int], None] | None = None,
) -> dict:
    """Evaluate a policy on ``episodes`` seeded episodes of one task, all episodes stepped in lockstep so the
    policy runs one batched forward per step.

    An episode counts as a success when ``info["success"]`` is true at any step (HPT's MetaWorld protocol), and
    it ends there; otherwise it runs to ``max_steps`` (500, MetaWorld's cap). Because an episode stops at its first
    success, ``success_at_end`` equals ``success_once`` here. Returns the ``cells[task]`` entry of metrics.json.
    """
    seeds = eval_seeds(episodes)
    envs = [make_task_env(task, s) for s in seeds]
    obs = np.stack([e.reset()[0] for e in envs]).astype(np.float32)
    alive = np.ones(episodes, dtype=bool)
    success = np.zeros(episodes, dtype=bool)
    steps = np.zeros(episodes, dtype=np.int64)
    try:
        for t in range(max_steps):
            idx = np.flatnonzero(alive)
            if idx.size == 0:
                break
            agent_obs, env_obs = split_obs(obs[idx])
            actions = np.clip(np.asarray(actor(agent_obs, env_obs), dtype=np.float32), -1.0, 1.0)
            if actions.shape != (idx.size, ACTION_DIM):
                raise RuntimeError(f"actor returned shape {actions.shape}, expected {(idx.size, ACTION_DIM)}")
            for j, i in enumerate(idx):
                o, _, terminated, truncated, info = envs[i].step(actions[j])
                obs[i] = o
                steps[i] = t + 1
                if info.get("success", 0.0) > 0:
                    success[i] = True
                if success[i] or terminated or truncated:
                    alive[i] = False
            if on_step is not None:
                on_step(t)
    finally:
        for e in envs:
            e.close()
    from ..evaluate import cell_summary  # imported here: MetaWorld collection loads this module without torch

    summary = cell_summary(
        [
            {"success_once": bool(ok), "success_at_end": bool(ok), "steps": int(n)}
            for ok, n in zip(success, steps, strict=True)
        ]
    )
    summary["seeds"] = [seeds[0], seeds[-1]] if episodes else []
    return summary
