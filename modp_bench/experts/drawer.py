"""Expert for ModpDrawer-v1 (e1..e3): grasp the handle along the drawer axis and pull it open.

Recipe (feasibility notes, "Procedural drawer"): move the TCP 10 cm in front of the handle along the drawer
axis, approach it, close the gripper until the fingers stop (at most 8 steps), then pull towards "handle + 4 cm
along the axis" each step, slowing down over the last centimetres so the drawer comes to rest (success needs it
static) and XArm6's weak gripper is not yanked open. The privileged state comes from the env's documented
accessors (``handle_pos``, ``drawer_axis``, ``drawer_qpos``, ``grasp_pose``, ``target_qpos``, ``travel``).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .base import RobotIO, _np, pose_of
from .core import Expert


class DrawerExpert(Expert):
    family = "drawer"
    standoff = 0.10  # m in front of the handle before the approach
    close_steps = 8  # cap on the closing steps; the pull starts once the fingers stop moving
    settle = 0.01  # opening change per step (0..1 scale) below which the fingers have stopped
    pull_lead = 0.04  # m ahead of the handle along the axis, per step
    slow_zone = 0.02  # m before the goal opening where the lead shrinks
    overshoot = 0.03  # fraction of travel past the success threshold to aim for
    fetch_pitch_deg = 0.0  # approach pitch for a mobile manipulator (its start pose is folded)

    def reset(self, env: Any, seed: int | None = None) -> None:
        super().reset(env, seed)
        u = env.unwrapped
        self.pitch_deg = self._pitch_from_tcp(u) if not self.io.has_base else self.fetch_pitch_deg
        # The cabinet is fixed and the drawer only translates along its axis: the grasp orientation, the
        # approach direction and the handle's offset from the drawer link are constant for the episode.
        grasp = u.grasp_pose(0.0, self.pitch_deg)
        self.g_q = _np(grasp.q).reshape(4)
        self.approach = _np(grasp.p).reshape(3) - _np(u.grasp_pose(1.0, self.pitch_deg).p).reshape(3)
        self.axis = _np(u.drawer_axis()).reshape(3)
        self.handle_offset = _np(u.handle_pos()).reshape(3) - pose_of(u.drawer_link)[0]
        self.travel = float(u.travel)
        self.goal = min(float(u.target_qpos) + self.overshoot * self.travel, self.travel - 0.002)
        self.qpos0 = float(_np(u.drawer_qpos()).reshape(-1)[0])
        self.phase = "pre"
        self.count = 0

    def _pitch_from_tcp(self, u: Any) -> float:
        """The downward tilt (deg) of the reset pose's approach axis: fixed arms start in the env's IK "ready"
        pose, whose pitch was chosen for reachability, so the grasp keeps it."""
        from transforms3d.quaternions import quat2mat

        from ..grid.families import TCP_AXES

        approach_local = np.asarray(TCP_AXES[u.family][0], dtype=np.float64)
        approach = quat2mat(self.io.tcp_pose()[1]) @ approach_local
        return float(np.clip(math.degrees(math.asin(np.clip(-approach[2], -1.0, 1.0))), 0.0, 45.0))

    def act(self, env: Any, obs: Any = None) -> np.ndarray:
        u = env.unwrapped
        io: RobotIO = self.io
        io.refresh()
        g = io.gripper
        tcp, _ = io.tcp_pose()
        drawer_p = pose_of(u.drawer_link)[0]
        g_p, g_q, axis, approach = drawer_p + self.handle_offset, self.g_q, self.axis, self.approach
        qpos = float(_np(u.drawer_qpos()).reshape(-1)[0])
        left = self.goal - qpos
        opening = io.opening()

        # Phase changes first, then the action of the phase reached, and changes that follow what the
        # policies observe (the opening, the drawer's position), not step counts (caps only): the
        # demonstrations stay a function of the observation (docs/experts.md).
        if self.phase == "pre" and np.linalg.norm(tcp - (g_p - approach * self.standoff)) < 0.01:
            self.phase = "approach"
        if self.phase == "approach" and np.linalg.norm(tcp - g_p) < 0.006:
            self.phase, self.count, self.last_opening = "close", 0, opening
        if self.phase == "close":
            stopped = self.count > 1 and abs(opening - self.last_opening) < self.settle
            self.last_opening = opening
            if stopped or self.count >= self.close_steps:
                self.phase = "pull"
        if self.phase == "pull" and left <= 0.002:
            self.phase, self.count = "release", 0

        if self.phase == "pre":
            return io.action(io.arm_action(g_p - approach * self.standoff, g_q), g.open)
        if self.phase == "approach":
            return io.action(io.arm_action(g_p, g_q, max_step=0.04), g.open)
        if self.phase == "close":
            self.count += 1
            return io.action(io.arm_action(g_p, g_q), g.closed)
        if self.phase == "pull":
            # Lead measured from the TCP (the hand may trail the grip point by a few mm in the grasp);
            # off-axis error is corrected towards the handle.
            lead = self.pull_lead * float(np.clip(left / self.slow_zone, 0.25, 1.0))
            err = g_p - tcp
            target = tcp + axis * lead + (err - axis * float(err @ axis))
            return io.action(io.arm_action(target, g_q, gain=1.0), g.closed)
        # Let go and back off: a drawer still clamped by the fingers can report a residual joint velocity
        # above the success test's 0.05 m/s while it no longer moves (seen with xArm6 on the knob).
        self.count += 1
        if self.count <= 3:
            return io.action(io.arm_action(tcp, g_q), g.open)
        return io.action(io.arm_action(g_p - approach * self.standoff, g_q, max_step=0.02), g.open)
