"""Joint-range variants of registered ManiSkill robots (paper agents alpha1..alpha3: Fetch variants).

Each grid agent with a ``base_uid`` becomes a subclass of that registered robot class, registered with
``@register_agent`` under the agent's own ``robot_uid``. Its ``joint_limits`` (from the grid YAML) are
written into the articulation in ``_after_loading_articulation``, i.e. before any controller is built, so
PhysX, the cached ``qlimits`` and the ``pd_joint_pos`` action space all see the narrowed bounds.

The EE controllers' IK (pinocchio) does not know the narrowed limits; physics clamps the joints.

Importing this module registers the variants of the packaged grid; :func:`register_grid_agents` registers
those of any other grid (``make_cell_env`` calls it).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch
from mani_skill.agents.base_agent import BaseAgent
from mani_skill.agents.registration import REGISTERED_AGENTS, register_agent
from mani_skill.agents.robots.fetch import Fetch

from ..errors import BenchError
from ..runtime import configure
from .config import AgentSpec, Grid, load_grid

configure()

#: Robot uids every grid env accepts. The env classes share this list; registration appends new variants.
SUPPORTED_ROBOTS: list[str] = ["panda", "xarm6_robotiq", "fetch"]

# uid -> (limits, base uid) of variants registered by this module, to re-register only on change.
_REGISTERED: dict[str, tuple[tuple[tuple[str, float, float], ...], str | None]] = {}


class JointRangeVariant:
    """Mixin for a robot class whose ``joint_limits`` narrow the URDF limits of some joints.

    Class attributes set by :func:`make_variant_class`: ``joint_limits`` (name -> (low, high) in rad or m),
    ``grid_source`` (the YAML file, for error messages) and ``agent_id`` (the grid agent, e.g. ``a2``).
    """

    joint_limits: dict[str, tuple[float, float]] = {}
    grid_source: str = ""
    agent_id: str = ""

    def _after_loading_articulation(self) -> None:  # noqa: D401 - ManiSkill hook
        super()._after_loading_articulation()  # type: ignore[misc]
        robot = self.robot  # type: ignore[attr-defined]
        joints = {j.name: j for j in robot.get_active_joints()}
        for name, (low, high) in self.joint_limits.items():
            field = f"agents.{self.agent_id}.joint_limits.{name}"
            if name not in joints:
                known = ", ".join(sorted(joints))
                raise BenchError(f"robot has no active joint {name!r} (known: {known})", self.grid_source, field)
            stock_low, stock_high = (float(x) for x in np.asarray(joints[name].limits).reshape(-1)[:2])
            eps = 1e-6
            if low < stock_low - eps or high > stock_high + eps:
                raise BenchError(
                    f"[{low}, {high}] is outside the URDF range [{stock_low:.4f}, {stock_high:.4f}]",
                    self.grid_source,
                    field,
                )
            joints[name].limits = np.array([[low, high]], dtype=np.float32)
        # Articulation.qlimits is a cached_property computed from the joints: drop the stale copy.
        robot.__dict__.pop("qlimits", None)

    def reset(self, init_qpos: torch.Tensor | None = None) -> None:
        """Reset, with the initial joint positions clipped into the narrowed ranges."""
        if init_qpos is not None and self.joint_limits:
            q = torch.as_tensor(init_qpos, dtype=torch.float32).clone()
            squeeze = q.ndim == 1
            q = q.reshape(-1, q.shape[-1])
            names = [j.name for j in self.robot.get_active_joints()]  # type: ignore[attr-defined]
            for name, (low, high) in self.joint_limits.items():
                i = names.index(name)
                q[:, i] = q[:, i].clamp(low, high)
            init_qpos = q[0] if squeeze else q
        super().reset(init_qpos)  # type: ignore[misc]


def make_variant_class(spec: AgentSpec, source: str) -> type[BaseAgent]:
    """Build (not register) the robot class of a grid agent with a ``base_uid``."""
    if spec.base_uid not in REGISTERED_AGENTS:
        raise BenchError(
            f"base robot {spec.base_uid!r} is not a registered ManiSkill agent", source, f"agents.{spec.id}.base_uid"
        )
    base = REGISTERED_AGENTS[spec.base_uid].agent_cls
    name = "Variant_" + "".join(c if c.isalnum() else "_" for c in spec.robot_uid)
    return type(
        name,
        (JointRangeVariant, base),
        {
            "uid": spec.robot_uid,
            "joint_limits": dict(spec.joint_limits),
            "grid_source": source,
            "agent_id": spec.id,
            "__doc__": f"{spec.description or spec.robot_uid} (grid agent {spec.id}, base {spec.base_uid}).",
            "__module__": __name__,
        },
    )


def register_grid_agents(grid: Grid) -> list[str]:
    """Register a robot class for every agent of ``grid`` that names a ``base_uid``; return their uids.

    An agent without ``base_uid`` must be a registered ManiSkill robot and may not set ``joint_limits``.
    Re-registering a uid with different limits (another grid file) overrides the earlier class.
    """
    uids = []
    for spec in grid.agents.values():
        where = f"agents.{spec.id}"
        if spec.base_uid is None:
            if spec.joint_limits:
                raise BenchError(
                    "joint_limits need a base_uid (the robot the variant derives from)",
                    grid.source,
                    f"{where}.joint_limits",
                )
            if spec.robot_uid not in REGISTERED_AGENTS:
                raise BenchError(
                    f"{spec.robot_uid!r} is not a registered ManiSkill agent", grid.source, f"{where}.robot_uid"
                )
            continue
        if spec.robot_uid == spec.base_uid:
            raise BenchError(
                "a variant needs its own robot_uid (different from base_uid)", grid.source, f"{where}.robot_uid"
            )
        if spec.base_uid not in REGISTERED_AGENTS:
            raise BenchError(
                f"base robot {spec.base_uid!r} is not a registered ManiSkill agent", grid.source, f"{where}.base_uid"
            )
        validate_joint_limits(spec, grid.source)
        key = (tuple(sorted((k, *v) for k, v in spec.joint_limits.items())), spec.base_uid)
        if _REGISTERED.get(spec.robot_uid) != key:
            override = spec.robot_uid in REGISTERED_AGENTS
            register_agent(override=override)(make_variant_class(spec, grid.source))
            _REGISTERED[spec.robot_uid] = key
        if spec.robot_uid not in SUPPORTED_ROBOTS:
            SUPPORTED_ROBOTS.append(spec.robot_uid)
        uids.append(spec.robot_uid)
    return uids


def validate_joint_limits(spec: AgentSpec, source: str) -> None:
    """Every narrowed joint exists in the base robot's URDF and the range lies inside the URDF range."""
    stock = stock_joint_limits(str(spec.base_uid))
    for name, (low, high) in spec.joint_limits.items():
        field = f"agents.{spec.id}.joint_limits.{name}"
        if name not in stock:
            known = ", ".join(sorted(stock))
            raise BenchError(f"{spec.base_uid} has no movable joint {name!r} (known: {known})", source, field)
        s_low, s_high = stock[name]
        if low < s_low - 1e-6 or high > s_high + 1e-6:
            raise BenchError(
                f"[{low}, {high}] is outside the URDF range [{s_low:.4f}, {s_high:.4f}] (variants only narrow)",
                source,
                field,
            )


def is_fetch(robot_uid: str) -> bool:
    """True for ``fetch`` and every registered robot class derived from ManiSkill's Fetch."""
    spec = REGISTERED_AGENTS.get(robot_uid)
    return spec is not None and issubclass(spec.agent_cls, Fetch)


def stock_joint_limits(robot_uid: str) -> dict[str, tuple[float, float]]:
    """URDF limits of every movable joint of a registered robot, read from its URDF file (no simulator)."""
    import xml.etree.ElementTree as ET

    cls = REGISTERED_AGENTS[robot_uid].agent_cls
    root = ET.parse(Path(str(cls.urdf_path))).getroot()
    out: dict[str, tuple[float, float]] = {}
    for joint in root.iter("joint"):
        lim = joint.find("limit")
        if joint.get("type") in ("revolute", "prismatic") and lim is not None:
            out[joint.get("name", "")] = (float(lim.get("lower", "-inf")), float(lim.get("upper", "inf")))
        elif joint.get("type") == "continuous":
            out[joint.get("name", "")] = (-math.inf, math.inf)
    return out


def narrowing(spec: AgentSpec) -> dict[str, float]:
    """Fraction of the stock range each narrowed joint keeps (e.g. 0.75), for display."""
    if not spec.joint_limits or spec.base_uid is None:
        return {}
    stock = stock_joint_limits(spec.base_uid)
    out = {}
    for name, (low, high) in spec.joint_limits.items():
        s_low, s_high = stock.get(name, (-math.inf, math.inf))
        out[name] = (high - low) / (s_high - s_low) if math.isfinite(s_high - s_low) else float("nan")
    return out


register_grid_agents(load_grid(None))
