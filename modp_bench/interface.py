"""The observation and action interface between a grid cell and a policy (docs/interface.md).

An interface turns a cell's ``state_dict`` observation into the agent part and the env part a policy reads
(paper Sec. 3, Eq. 1-2: they enter through separate stems), turns the raw ``pd_ee_delta_pose`` action into the
action the policy predicts and back, and says which cells share stems, heads and normalisers:

- ``per-agent``: the raw state (qpos, qvel, TCP pose | every task entry), one stem, head and min-max normaliser
  per agent id and per env id. Nothing ties two robots or two envs together but the trunk.
- ``shared``: features with one meaning on every robot, in the robot's base frame: the TCP orientation as the
  6-D pair of canonical tool axes (approach, closing) and the gripper opening (0 closed .. 1 open); env
  features as base-frame vectors between tool, object and target; no absolute position and no joint state.
  One agent stem and one z-score normaliser for every robot, one env stem and normaliser per env layout
  (``env_id``: the three drawers share one), one head for the 6 end-effector entries and the gripper (its
  action canonicalised to +1 open) shared by every robot, and a head per family for the entries only that
  family has (Fetch's body and base).
- ``proprio``: HPT's own layout. Each robot's proprioception enters through its own stem and normaliser (keyed
  by agent id, as HPT keys proprioception stems by embodiment): ``shared``'s tool features followed by the
  joint positions of the arm and body, each relative to that robot's own joint range, ``2 (q - low) / (high -
  low) - 1`` (the grid's narrowed limits where it sets them), or ``sin q, cos q`` for an unbounded (roll)
  joint. Env features, env stems and normalisers, and the heads and the action encoding are ``shared``'s.

Arrays are per step: every function takes and returns ``[T, ...]``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from .errors import BenchError
from .grid.config import Grid
from .grid.families import BASE_YAW_QPOS, GRIPPERS, SHARED_ACTION_DIM, TCP_AXES

INTERFACES = ("per-agent", "shared", "proprio")
#: The stem / normaliser key every robot shares under ``shared``.
ROBOT_KEY = "robot"
#: The head key of the shared end-effector + gripper entries under ``shared``.
EE_HEAD = "ee"

ObsArrays = Mapping[str, Mapping[str, np.ndarray]]


def rows(x: Any) -> np.ndarray:
    """A per-step array ``[T, ...]`` (numpy or torch) as float32 ``[T, d]``."""
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    x = np.asarray(x, dtype=np.float32)
    return x.reshape(x.shape[0], -1)


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """``[T, 4]`` quaternions (w, x, y, z; SAPIEN's order) -> ``[T, 3, 3]`` rotation matrices."""
    q = q / np.linalg.norm(q, axis=-1, keepdims=True).clip(1e-12)
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


class Interface:
    """``per-agent``: the raw state split as :func:`modp_bench.data.store.split_obs_arrays` does, keyed by id."""

    name = "per-agent"
    #: Normaliser of the observation parts: ``minmax`` | ``zscore`` (:mod:`modp_bench.data.normalize`).
    obs_normalizer = "minmax"

    def __init__(self, grid: Grid) -> None:
        self.grid = grid

    def agent_key(self, agent: str) -> str:
        """Cells whose agents have the same key share the agent stem and the agent-part normaliser."""
        return agent

    def env_key(self, env: str) -> str:
        """Cells whose envs have the same key share the env stem and the env-part normaliser."""
        return env

    def head_layout(self, agent: str, action_dim: int) -> list[tuple[str, int]]:
        """``[(head key, size), ...]`` in action order: agents that name the same key share that head (and the
        action normaliser of those entries)."""
        return [(agent, int(action_dim))]

    def encode_obs(self, obs: ObsArrays, agent: str, env: str) -> tuple[np.ndarray, np.ndarray]:
        """``(agent [T, da], env [T, de])`` from the nested ``state_dict`` arrays ``{"agent": {...}, "extra":
        {...}}``, each ``[T, ...]``."""
        from .data.store import split_obs_arrays

        return split_obs_arrays(obs)

    def encode_actions(self, actions: np.ndarray, agent: str) -> np.ndarray:
        """Raw actions ``[T, A]`` -> the actions the policy predicts ``[T, A]``."""
        return np.asarray(actions, np.float32)

    def decode_actions(self, actions: np.ndarray, agent: str) -> np.ndarray:
        """The inverse of :meth:`encode_actions`."""
        return np.asarray(actions, np.float32)

    def sharing(self, agents: list[str], envs: list[str], action_dims: Mapping[str, int]) -> dict[str, Any]:
        """Which stems and heads the policy builds and which ids use them (weights_only-safe, stored in the
        checkpoint): ``{"agent": {a: key}, "env": {e: key}, "heads": {a: [[key, size], ...]}}``."""
        return {
            "agent": {a: self.agent_key(a) for a in agents},
            "env": {e: self.env_key(e) for e in envs},
            "heads": {a: [[k, n] for k, n in self.head_layout(a, action_dims[a])] for a in agents},
        }


class SharedInterface(Interface):
    """``shared``: base-frame features with one meaning on every robot (module docstring)."""

    name = "shared"
    obs_normalizer = "zscore"

    def family(self, agent: str) -> str:
        fam = self.grid.agents[agent].family
        if fam not in GRIPPERS:
            raise BenchError(
                f"the shared interface knows the families {', '.join(GRIPPERS)}, not {fam!r}",
                self.grid.source,
                f"agents.{agent}.family",
            )
        return fam

    def agent_key(self, agent: str) -> str:
        return ROBOT_KEY

    def env_key(self, env: str) -> str:
        env_id = self.grid.envs[env].env_id
        if env_id not in ENV_FEATURES:
            raise BenchError(
                f"the shared interface has no features for {env_id} (known: {', '.join(ENV_FEATURES)})",
                self.grid.source,
                f"envs.{env}.env_id",
            )
        return env_id

    def head_layout(self, agent: str, action_dim: int) -> list[tuple[str, int]]:
        extra = int(action_dim) - SHARED_ACTION_DIM
        return [(EE_HEAD, SHARED_ACTION_DIM)] + ([(self.family(agent), extra)] if extra > 0 else [])

    def base_rotation(self, qpos: np.ndarray, family: str) -> np.ndarray:
        """World-from-base rotations ``[T, 3, 3]``: the base's yaw joint for mobile robots, else identity (every
        grid env places the robot's root unrotated; tests/test_interface.py checks it in the simulator)."""
        t = qpos.shape[0]
        if family not in BASE_YAW_QPOS:
            return np.broadcast_to(np.eye(3, dtype=np.float32), (t, 3, 3))
        yaw = qpos[:, BASE_YAW_QPOS[family]]
        c, s, z, o = np.cos(yaw), np.sin(yaw), np.zeros_like(yaw), np.ones_like(yaw)
        return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)

    def encode_obs(self, obs: ObsArrays, agent: str, env: str) -> tuple[np.ndarray, np.ndarray]:
        fam = self.family(agent)
        extra = {k: rows(v) for k, v in obs["extra"].items()}
        qpos = rows(obs["agent"]["qpos"])
        rot = self.base_rotation(qpos, fam)

        def in_base(v: np.ndarray) -> np.ndarray:  # world vectors [T, 3] -> base frame
            return np.einsum("tji,tj->ti", rot, v)

        tcp_rot = quat_to_matrix(extra["tcp_pose"][:, 3:7])
        approach, closing = (np.asarray(v, np.float32) for v in TCP_AXES[fam])
        g = GRIPPERS[fam]
        opening = (qpos[:, list(g.qpos)].mean(1, keepdims=True) - g.q_closed) / (g.q_open - g.q_closed)
        agent_vec = np.concatenate([in_base(tcp_rot @ approach), in_base(tcp_rot @ closing), opening], 1)
        env_vec = np.concatenate([f(extra, in_base) for f in ENV_FEATURES[self.env_key(env)]], 1)
        return agent_vec.astype(np.float32), env_vec.astype(np.float32)

    def encode_actions(self, actions: np.ndarray, agent: str) -> np.ndarray:
        g = GRIPPERS[self.family(agent)]
        out = np.array(actions, np.float32, copy=True)
        raw = out[:, g.action]
        out[:, g.action] = 2.0 * (raw - g.action_closed) / (g.action_open - g.action_closed) - 1.0
        return out

    def decode_actions(self, actions: np.ndarray, agent: str) -> np.ndarray:
        g = GRIPPERS[self.family(agent)]
        out = np.array(actions, np.float32, copy=True)
        out[:, g.action] = g.action_closed + (out[:, g.action] + 1.0) * 0.5 * (g.action_open - g.action_closed)
        return out


def _p(extra: Mapping[str, np.ndarray], key: str) -> np.ndarray:
    return extra[key][:, :3]


#: Env features of the shared interface per ``env_id``: functions of (extra entries, world->base) -> [T, d].
ENV_FEATURES = {
    "ModpDrawer-v1": (
        lambda x, b: b(x["tcp_to_handle_pos"]),
        lambda x, b: b(x["drawer_axis"]),
        lambda x, b: x["drawer_qpos"],
        lambda x, b: x["open_frac"],
    ),
    "ModpPushCube-v1": (
        lambda x, b: b(_p(x, "obj_pose") - _p(x, "tcp_pose")),
        lambda x, b: b(x["goal_pos"] - _p(x, "obj_pose")),
    ),
    "ModpPlaceSphere-v1": (
        lambda x, b: b(x["tcp_to_obj_pos"]),
        lambda x, b: b(x["bin_pos"] - _p(x, "obj_pose")),
        lambda x, b: x["is_grasped"],
    ),
}

#: Joints in ``qpos`` order per family (ManiSkill 3.0.1's active joints; tests/test_interface_proprio.py checks
#: them in the simulator), and which of them enter ``proprio``'s agent part: the arm and the body, not Fetch's
#: base (``root_x``, ``root_y``: a position in the world; ``root_z_rotation``: a heading in the world, which the
#: base frame already removes) and not the finger joints (the tool features' gripper opening says it).
QPOS_JOINTS: dict[str, tuple[str, ...]] = {
    "panda": tuple(f"panda_joint{i}" for i in range(1, 8)) + ("panda_finger_joint1", "panda_finger_joint2"),
    "xarm6": tuple(f"joint{i}" for i in range(1, 7))
    + tuple(
        f"{j}_joint"
        for j in "left_outer_knuckle left_inner_knuckle right_outer_knuckle right_inner_knuckle left_inner_finger "
        "right_inner_finger".split()
    ),
    "fetch": tuple(
        f"{j}_joint"
        for j in "root_x_axis root_y_axis root_z_rotation torso_lift head_pan shoulder_pan head_tilt shoulder_lift "
        "upperarm_roll elbow_flex forearm_roll wrist_flex wrist_roll r_gripper_finger l_gripper_finger".split()
    ),
}
PROPRIO_JOINTS: dict[str, tuple[str, ...]] = {
    "panda": QPOS_JOINTS["panda"][:7],
    "xarm6": QPOS_JOINTS["xarm6"][:6],
    "fetch": QPOS_JOINTS["fetch"][3:13],
}
#: Number of tool features (``shared``'s agent part) at the start of ``proprio``'s agent part.
TOOL_DIM = 7


class ProprioInterface(SharedInterface):
    """``proprio``: HPT's layout, a proprioception stem per embodiment over ``shared``'s tool features plus
    range-relative joint positions; env part, heads and actions as ``shared`` (module docstring)."""

    name = "proprio"

    def __init__(self, grid: Grid) -> None:
        super().__init__(grid)
        self._joints: dict[str, list[tuple[int, float, float]]] = {}

    def agent_key(self, agent: str) -> str:
        self.family(agent)  # an unknown family: BenchError
        return agent

    def joint_ranges(self, agent: str) -> list[tuple[int, float, float]]:
        """``[(qpos index, low, high), ...]`` of the joints in ``agent``'s proprioception, in ``qpos`` order: the
        URDF limits of its robot (the base robot's for a variant) with the grid's ``joint_limits`` over them;
        ``low = -inf, high = inf`` for an unbounded joint."""
        if agent not in self._joints:
            from .runtime import configure

            configure()  # before mani_skill is imported: where it finds the robots' URDFs
            from .grid.agents import stock_joint_limits  # reads the URDF, builds no simulator

            spec = self.grid.agents[agent]
            fam = self.family(agent)
            limits = {**stock_joint_limits(spec.base_uid or spec.robot_uid), **spec.joint_limits}
            missing = [j for j in PROPRIO_JOINTS[fam] if j not in limits]
            if missing:
                raise BenchError(
                    f"the proprio interface reads {', '.join(missing)}, which {spec.robot_uid} has not",
                    self.grid.source,
                    f"agents.{agent}.robot_uid",
                )
            names = QPOS_JOINTS[fam]
            self._joints[agent] = [(names.index(j), *map(float, limits[j])) for j in PROPRIO_JOINTS[fam]]
        return self._joints[agent]

    def joint_features(self, qpos: np.ndarray, agent: str) -> np.ndarray:
        """``[T, n]``: per joint ``2 (q - low) / (high - low) - 1`` (-1 at the low limit, +1 at the high one; not
        clipped), or ``sin q, cos q`` where the joint is unbounded."""
        cols = []
        for i, low, high in self.joint_ranges(agent):
            q = qpos[:, i]
            if np.isfinite(low) and np.isfinite(high):
                cols.append(2.0 * (q - low) / (high - low) - 1.0)
            else:
                cols += [np.sin(q), np.cos(q)]
        return np.stack(cols, 1).astype(np.float32)

    def encode_obs(self, obs: ObsArrays, agent: str, env: str) -> tuple[np.ndarray, np.ndarray]:
        tool, env_vec = super().encode_obs(obs, agent, env)
        joints = self.joint_features(rows(obs["agent"]["qpos"]), agent)
        return np.concatenate([tool, joints], 1), env_vec


_CLASSES = {"per-agent": Interface, "shared": SharedInterface, "proprio": ProprioInterface}


def get_interface(name: str, grid: Grid, file: str | None = None) -> Interface:
    """The interface called ``name`` over ``grid``; a BenchError naming ``file`` and ``interface`` if unknown."""
    if name not in _CLASSES:
        raise BenchError(f"unknown interface {name!r} (known: {', '.join(INTERFACES)})", file, "interface")
    return _CLASSES[name](grid)


def obs_arrays(obs: Mapping[str, Any]) -> dict[str, dict[str, np.ndarray]]:
    """A ``num_envs=1`` ``state_dict`` observation as the one-step arrays :meth:`Interface.encode_obs` reads."""
    return {part: {k: rows(v).reshape(1, -1) for k, v in leaves.items()} for part, leaves in obs.items()}
