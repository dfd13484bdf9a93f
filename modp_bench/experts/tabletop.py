"""Experts for the tabletop envs: PushCube (e4) and PlaceSphere (e5).

Both read the object / goal / bin poses from ``env.unwrapped`` and servo the TCP through a few phases; every
phase is closed loop (targets are recomputed from the current state each step), so a slow or partially
failing IK step only delays the phase.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .base import RobotIO, pose_of, rotation_vector
from .core import Expert


class PushCubeExpert(Expert):
    """Push the cube along +x into the goal disc (PushCube-v1: goal = cube + 0.2 m in x, radius 0.1 m).

    Phases: close the gripper and bring the finger tips above a point behind the cube; lower them to just
    above the table; push, steering so that the line tips -> cube points at the goal, until the cube is
    within 2 cm of the goal centre. The servoed point is the finger tips (``RobotIO.tip_offset``), not the
    TCP, so Fetch (TCP = palm) and the arms with a fingertip TCP behave alike.
    """

    family = "push_cube"
    hover = 0.07  # m, tip height while moving behind the cube
    behind = 0.04  # m between the cube centre and the tips when the push starts (half size 0.02)
    push_z = 0.015  # m, tip height while pushing (cube spans 0 .. 0.04)
    push_speed = 0.03  # m per step, commanded translation while pushing
    mobile_pitch = (0.85, 70.0, 1.1, 35.0)

    def reset(self, env: Any, seed: int | None = None) -> None:
        super().reset(env, seed)
        self.goal = pose_of(env.unwrapped.goal_region)[0]  # kinematic: fixed for the episode
        self.phase = "above"

    def act(self, env: Any, obs: Any = None) -> np.ndarray:
        u = env.unwrapped
        io: RobotIO = self.io
        io.refresh()
        cube, _ = pose_of(u.obj)
        goal = self.goal
        tcp, _ = io.tcp_pose()
        off = io.tip_offset()
        tip = tcp + off
        to_goal = goal[:2] - cube[:2]
        dist = float(np.linalg.norm(to_goal))
        direction = to_goal / dist if dist > 1e-6 else np.array([1.0, 0.0])
        start_xy = cube[:2] - direction * self.behind
        grip = io.gripper.closed if io.gripper else None

        if self.phase == "above":
            target = np.array([*start_xy, self.hover])
            if np.linalg.norm(tip[:2] - start_xy) < 0.01:
                self.phase, self.stall, self.low_z = "lower", 0, float(tip[2])
            return io.action(io.arm_action(target - off, self.hand_orientation(target)), grip)
        if self.phase == "lower":
            # Push from where the descent stalls if the tips are below the cube's top (the narrowed Fetch a3
            # cannot fold its elbow enough to bring them to 1.5 cm next to its torso).
            self.stall = self.stall + 1 if tip[2] > self.low_z - 0.001 else 0
            self.low_z = min(self.low_z, float(tip[2]))
            if abs(tip[2] - self.push_z) < 0.008 or (self.stall >= 4 and tip[2] < 2 * u.cube_half_size - 0.008):
                self.phase = "push"
            target = np.array([*start_xy, self.push_z])
            return io.action(io.arm_action(target - off, self.hand_orientation(target)), grip)
        # push: move through the cube towards the goal, correcting the lateral offset of tips vs cube
        lateral = np.array([-direction[1], direction[0]])
        side = float(np.dot(tip[:2] - cube[:2], lateral))
        target_xy = tip[:2] if dist < 0.02 else tip[:2] + direction * self.push_speed - lateral * side
        target = np.array([*target_xy, self.push_z])
        return io.action(io.arm_action(target - off, self.hand_orientation(target), gain=1.0), grip)


class PlaceSphereExpert(Expert):
    """Pick the sphere and drop it into the shallow bin (PlaceSphere-v1).

    Success needs the sphere within 5 mm (xy) of the bin centre, at rest, and not grasped, so the transfer
    servo aligns the *sphere* (not the hand) over the bin, lowers it until it almost touches, then releases.
    The grasp point is the centre of the lowest 2 cm of the fingers (``RobotIO.tip_offset(0.02)``).
    """

    family = "place_sphere"
    hover = 0.07  # m, pad height above the sphere centre before the descent
    carry = 0.04  # m, sphere height above its resting height in the bin while carried (rim: 1.25 cm)
    close_steps = 6  # cap: lift after this many closing steps even if the grasp test has not fired
    open_steps = 4
    release_height = 0.010  # m above the resting height: release here (the bin rim is 1.25 cm high)
    pad_span = 0.02
    mobile_pitch = (0.95, 60.0, 1.10, 30.0)

    def reset(self, env: Any, seed: int | None = None) -> None:
        super().reset(env, seed)
        self.phase = "above"
        self.count = 0

    def act(self, env: Any, obs: Any = None) -> np.ndarray:
        u = env.unwrapped
        io: RobotIO = self.io
        io.refresh()
        g = io.gripper
        sphere, _ = pose_of(u.obj)
        bin_p, _ = pose_of(u.bin)
        tcp, _ = io.tcp_pose()
        r = float(u.radius)
        rest_z = bin_p[2] + float(u.block_half_size[0]) + r  # sphere centre when resting in the bin
        grasped = bool(np.asarray(u.agent.is_grasping(u.obj)).reshape(-1)[0])
        off = io.tip_offset(self.pad_span)
        pad = tcp + off
        off_xy = float(np.linalg.norm(sphere[:2] - bin_p[:2]))

        # Phase changes first, then the action of the phase reached: the state at which a change fires gets
        # the new phase's action, and changes follow what the policies observe (the grasp test, the sphere's
        # height) rather than step counts, so the demonstrations are a function of the observation
        # (docs/experts.md). The step counts are caps only.
        if self.phase == "above" and np.linalg.norm(pad[:2] - sphere[:2]) < 0.008:
            self.phase = "descend"
        if self.phase == "descend" and np.linalg.norm(pad - sphere) < 0.006:
            self.phase, self.count = "close", 0
        if self.phase == "close" and (grasped or self.count >= self.close_steps):
            self.phase = "lift"
        if self.phase == "lift" and sphere[2] > rest_z + self.carry - 0.02:
            self.phase = "transfer"
        if self.phase == "transfer" and off_xy < 0.002:
            # Over the bin and done re-pitching (the hand's rotation would swing the sphere while lowering).
            if np.linalg.norm(rotation_vector(io.tcp_pose()[1], self.hand_orientation(bin_p))) < 0.05:
                self.phase, self.count, self.last_z = "lower", 0, float(sphere[2])
        if self.phase == "lower":
            # Release low enough that the sphere cannot bounce out, or where the descent stalls on the rim
            # (Fetch's pitched fingers touch the bin's side walls ~1 cm above the resting height); the
            # sphere-sized hole then centres it, so a stalled release tolerates a few mm more offset.
            self.count = self.count + 1 if sphere[2] > self.last_z - 0.001 else 0
            self.last_z = min(self.last_z, float(sphere[2]))
            low = sphere[2] < rest_z + self.release_height and off_xy < 0.003
            # Fetch's pitched fingers stop on the bin's walls ~1 cm up: release at the rim instead of counting
            # stalled steps (a counter the policies cannot observe).
            at_rim = self.io.has_base and sphere[2] < rest_z + 0.015 and off_xy < 0.006
            stalled = self.count >= 3 and sphere[2] < rest_z + 0.015 and off_xy < 0.006
            if low or at_rim or stalled:
                self.phase, self.count = "release", 0
        if self.phase == "release" and self.count >= self.open_steps:
            self.phase = "retreat"

        # Fetch re-pitches with the distance of the sphere (carried or not) or, once over it, of the bin.
        q = self.hand_orientation(bin_p if self.phase in ("lower", "release", "retreat") else sphere)
        if self.phase == "above":
            target = sphere + np.array([0.0, 0.0, self.hover])
            return io.action(io.arm_action(target - off, q), g.open)
        if self.phase == "descend":
            return io.action(io.arm_action(sphere - off, q, max_step=0.04), g.open)
        if self.phase == "close":
            self.count += 1
            return io.action(io.arm_action(sphere - off, q), g.closed)
        if self.phase == "lift":
            target = np.array([tcp[0], tcp[1], tcp[2] + (rest_z + self.carry - sphere[2])])
            return io.action(io.arm_action(target, q, max_step=0.05), g.closed)
        if self.phase == "transfer":
            want = np.array([bin_p[0], bin_p[1], rest_z + self.carry])
            return io.action(io.arm_action(tcp + (want - sphere), q, max_step=0.05), g.closed)
        if self.phase == "lower":
            want = np.array([bin_p[0], bin_p[1], rest_z + 0.003])
            step = 0.02 if sphere[2] > rest_z + 0.02 else 0.008
            return io.action(io.arm_action(tcp + (want - sphere), q, max_step=step), g.closed)
        if self.phase == "release":
            self.count += 1
            return io.action(io.arm_action(tcp, q), g.open)
        target = np.array([tcp[0], tcp[1], rest_z + self.hover])
        return io.action(io.arm_action(target, q, max_step=0.03), g.open)
