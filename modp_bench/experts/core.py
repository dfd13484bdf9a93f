"""The ``Expert`` interface and the episode runner shared by ``modp-bench experts`` and ``modp-bench collect``."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .base import RobotIO


def quiet_maniskill() -> None:
    """Hide ManiSkill's per-build warnings (no CUDA render device ...) and INFO lines under rich progress."""
    import logging
    import warnings

    from mani_skill import logger

    logger.setLevel(logging.ERROR)
    warnings.filterwarnings("ignore", module="gymnasium")
    warnings.filterwarnings("ignore", category=UserWarning, module="mani_skill")


class Expert:
    """A scripted, closed-loop policy with privileged state.

    ``reset(env, seed)`` is called right after ``env.reset(seed=seed)``; ``act(env, obs)`` returns the raw
    action of the env's control mode (a float32 vector in ``env.action_space``).
    """

    family: str = ""

    def reset(self, env: Any, seed: int | None = None) -> None:
        # One RobotIO per built robot (a reconfiguration builds a new agent): it caches the finger meshes.
        io = getattr(self, "io", None)
        if io is None or io.agent is not env.unwrapped.agent:
            io = RobotIO(env)
        io.refresh()
        self.io = io
        self.seed = seed
        self.q_reset = self.io.tcp_pose()[1]

    def act(self, env: Any, obs: Any = None) -> np.ndarray:  # pragma: no cover - interface
        raise NotImplementedError

    #: Hand pitch (deg below horizontal) of a mobile manipulator at the table: ``(near_m, near_deg, far_m,
    #: far_deg)`` -- the pitch is interpolated in the horizontal distance from the arm's root link (Fetch's
    #: torso) to the target; ``None`` keeps the reset orientation.
    mobile_pitch: tuple[float, float, float, float] | None = None

    def hand_orientation(self, target: np.ndarray | None = None) -> np.ndarray:
        """The world orientation the hand should hold (for reaching ``target``, world xyz).

        Fixed arms keep their reset orientation (gripper pointing down). A mobile manipulator (Fetch, whose
        controller has a ``base`` part) starts pitched 60 deg down, which ends its reach at table height near
        x = -0.07; it pitches steeply for targets close to its torso (the narrowed a3 cannot fold its elbow
        enough otherwise) and flatter for far ones, about the robot's lateral axis.
        """
        if not self.io.has_base or self.mobile_pitch is None:
            return self.q_reset
        from transforms3d.euler import euler2quat
        from transforms3d.quaternions import mat2quat

        from .base import pose_of, qmult

        near_m, near_deg, far_m, far_deg = self.mobile_pitch
        pitch = far_deg
        if target is not None:
            root = pose_of(self.io.arm.root_link)[0]
            d = float(np.linalg.norm(np.asarray(target)[:2] - root[:2]))
            pitch = float(np.interp(d, [near_m, far_m], [near_deg, far_deg]))
        q_root = mat2quat(self.io.root_rotation())
        return qmult(q_root, euler2quat(0.0, np.deg2rad(pitch), 0.0))


@dataclass
class EpisodeResult:
    seed: int
    success: bool  # success at any step (the episode stops at the first success)
    steps: int  # env steps taken
    wall_s: float  # wall time of the episode, reset included
    expert_s: float = 0.0  # CPU seconds in ``Expert.act`` (wall clocks swing with a shared machine's load)
    actions: list[np.ndarray] = field(default_factory=list)


def flag(x: Any) -> bool:
    """The first element of a ManiSkill ``info`` entry or terminal flag (tensor or array) as a bool."""
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    return bool(np.asarray(x).reshape(-1)[0])


def run_episode(
    env: Any,
    expert: Expert,
    seed: int,
    on_step: Callable[[int], None] | None = None,
    stop_at_success: bool = True,
) -> EpisodeResult:
    """Run one expert episode on ``env`` (the grid's wrapped env, time limit included) from ``seed``.

    The episode ends at the first ``info["success"]`` (the env's own test) or when the time limit truncates it.
    """
    t0 = time.perf_counter()
    obs, info = env.reset(seed=seed)
    expert.reset(env, seed)
    steps, success, expert_s, actions = 0, False, 0.0, []
    while True:
        t = time.process_time()
        action = expert.act(env, obs)
        expert_s += time.process_time() - t
        actions.append(action)
        obs, _, terminated, truncated, info = env.step(action)
        steps += 1
        if on_step is not None:
            on_step(steps)
        success = success or flag(info["success"])
        if (success and stop_at_success) or flag(truncated) or (flag(terminated) and not success):
            break
    wall = time.perf_counter() - t0
    return EpisodeResult(seed=seed, success=success, steps=steps, wall_s=wall, expert_s=expert_s, actions=actions)
