"""Shared machinery of the scripted experts: the robot's action layout and a closed-loop EE servo.

An expert sees the same env as a policy (the grid's control mode, ``pd_ee_delta_pose``, and episode limit) and
emits the *raw* action of that control mode, but it reads privileged simulator state through
``env.unwrapped``. Everything robot-specific is read from the controllers ManiSkill built for the episode
(action slices, bounds, the gripper's normalisation), not from the robot uid, so the Fetch joint-range
variants and any future robot with the same controller types work unchanged.

Controller facts this module relies on (ManiSkill 3.0.1, ``PDEEPoseController`` with ``use_delta``):

* the translation part is normalised to [-1, 1] and scaled to ``[pos_lower, pos_upper]`` metres, expressed in
  the controller's root link frame (Fetch: ``torso_lift_link``, which yaws with the base);
* the rotation part is clipped to norm 1 and multiplied by ``rot_lower`` -- a *negative* bound -- so the
  commanded rotation vector (root-aligned, about the EE) is ``-|rot_lower| * a``;
* each delta is taken from the *current* EE pose, and the PD drive covers only ~1/3 of a commanded move
  within one control step, so the servo below is closed loop with a gain above 1.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import BenchError


def _np(x: Any) -> np.ndarray:
    """A torch tensor or array of shape [1, ...] (num_envs = 1) as a float64 numpy array without the batch."""
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    x = np.asarray(x, dtype=np.float64)
    return x[0] if x.ndim > 1 and x.shape[0] == 1 else x


def pose_of(entity: Any) -> tuple[np.ndarray, np.ndarray]:
    """World ``(p [3], q [4] wxyz)`` of a ManiSkill actor or link (batch of one).

    With one CPU sub-scene this reads the underlying SAPIEN object directly (~1 us) instead of building a
    batched ManiSkill ``Pose`` (~100 us); both read the same simulator state.
    """
    objs = getattr(entity, "_objs", None)
    if objs is not None and len(objs) == 1:
        obj = objs[0]
        pose = obj.entity_pose if hasattr(obj, "entity_pose") else obj.pose
        return np.asarray(pose.p, dtype=np.float64), np.asarray(pose.q, dtype=np.float64)
    pose = entity.pose
    return _np(pose.p).reshape(3), _np(pose.q).reshape(4)


def matrix_of(entity: Any) -> np.ndarray:
    """World 4x4 transform of a ManiSkill actor or link (batch of one), via SAPIEN's own conversion."""
    objs = getattr(entity, "_objs", None)
    if objs is not None and len(objs) == 1:
        obj = objs[0]
        pose = obj.entity_pose if hasattr(obj, "entity_pose") else obj.pose
        return np.asarray(pose.to_transformation_matrix(), dtype=np.float64)
    p, q = pose_of(entity)
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = quat2mat(q), p
    return m


def qmult(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of wxyz quaternions (plain numpy: this runs every control step)."""
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ]
    )


def quat2mat(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a (normalised) wxyz quaternion."""
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def rotation_vector(q_from: np.ndarray, q_to: np.ndarray) -> np.ndarray:
    """World-frame rotation vector ``w`` (axis * angle, |angle| <= pi) with ``R(w) * q_from = q_to``."""
    q_from = np.asarray(q_from, dtype=np.float64)
    inv = np.array([q_from[0], -q_from[1], -q_from[2], -q_from[3]]) / float(q_from @ q_from)
    q_err = qmult(np.asarray(q_to, dtype=np.float64), inv)
    if q_err[0] < 0:  # the short way round
        q_err = -q_err
    s = float(np.linalg.norm(q_err[1:]))
    if s < 1e-12:
        return np.zeros(3)
    angle = 2.0 * np.arctan2(s, q_err[0])
    return q_err[1:] / s * angle


@dataclass(frozen=True)
class GripperValues:
    """The raw gripper action that opens / closes the gripper fully."""

    open: float
    closed: float


class RobotIO:
    """Turns world-frame wishes ("TCP to p, orientation q, gripper closed") into one raw action vector.

    Built from ``env.unwrapped.agent.controller`` when an expert first meets a robot (and again after a
    reconfiguration builds a new one); poses read in a control step are cached until :meth:`refresh`.
    """

    def __init__(self, env: Any) -> None:
        base = env.unwrapped
        self.agent = base.agent
        controller = self.agent.controller
        mapping = getattr(controller, "action_mapping", None)
        if mapping is None or "arm" not in mapping:
            raise BenchError(
                f"the expert needs a combined controller with an 'arm' part (control mode {base.control_mode!r})",
                None,
                "control_mode",
            )
        self.control_mode = base.control_mode
        self.slices = {name: slice(int(a), int(b)) for name, (a, b) in mapping.items()}
        self.dim = max(s.stop for s in self.slices.values())
        arm = controller.controllers["arm"]
        cfg = arm.config
        if type(arm).__name__ != "PDEEPoseController" or not cfg.use_delta or cfg.use_target:
            raise BenchError(
                f"the experts drive a delta EE-pose arm controller, got {type(arm).__name__} "
                f"(use_delta={cfg.use_delta}, use_target={cfg.use_target}) in control mode {base.control_mode!r}",
                None,
                "control_mode",
            )
        if cfg.frame != "root_translation:root_aligned_body_rotation":
            raise BenchError(f"unsupported EE controller frame {cfg.frame!r}", None, "control_mode")
        self.arm = arm
        self.pos_bound = np.broadcast_to(np.asarray(cfg.pos_upper, dtype=np.float64), 3).copy()
        self.rot_scale = float(np.asarray(cfg.rot_lower).reshape(-1)[0])  # negative in ManiSkill 3.0.1
        self.tcp = self.agent.tcp
        self.gripper_key = next((k for k in self.slices if k.startswith("gripper") and self._width(k) == 1), None)
        self.gripper = self._gripper_values() if self.gripper_key else None
        self.has_base = "base" in self.slices
        self._finger_links = [
            getattr(self.agent, n) for n in ("finger1_link", "finger2_link") if hasattr(self.agent, n)
        ]
        self._finger_local: list[tuple[Any, np.ndarray]] | None = None
        self._root_rot: np.ndarray | None = None
        self.refresh()

    def _width(self, key: str) -> int:
        s = self.slices[key]
        return s.stop - s.start

    def _gripper_values(self) -> GripperValues:
        ctrl = self.agent.controller.controllers[self.gripper_key]
        if ctrl.config.normalize_action:
            # Normalised mimic/joint controllers map -1 to the lower joint bound, i.e. fingers together.
            return GripperValues(open=1.0, closed=-1.0)
        # Absolute joint targets (xArm6 Robotiq knuckle in pd_ee_delta_pose): 0 open ... 0.81 closed, so the
        # action-space bounds *are* the joint targets; the knuckle joint closes towards its upper bound.
        low = float(np.asarray(ctrl.single_action_space.low).reshape(-1)[0])
        high = float(np.asarray(ctrl.single_action_space.high).reshape(-1)[0])
        return GripperValues(open=low, closed=high)

    # --- state -----------------------------------------------------------------------------------------
    def refresh(self) -> None:
        """Forget the poses read during the previous control step (call once at the start of ``act``)."""
        self._tcp = None
        self._fingers = None
        if self.has_base:
            self._root_rot = None

    def opening(self) -> float:
        """The gripper's opening, 0 closed .. 1 open: the measure the shared interface gives the policies
        (``modp_bench.interface``, from the family's finger joints in ``grid/families.py``)."""
        from ..grid.envs.drawer import robot_family
        from ..grid.families import GRIPPERS

        g = GRIPPERS[robot_family(self.agent.uid)]
        q = _np(self.agent.robot.get_qpos()).reshape(-1)
        return float((q[list(g.qpos)].mean() - g.q_closed) / (g.q_open - g.q_closed))

    def tcp_pose(self) -> tuple[np.ndarray, np.ndarray]:
        if self._tcp is None:
            self._tcp = pose_of(self.tcp)
        return self._tcp

    def finger_points(self) -> np.ndarray:
        """World-frame vertices of the finger links' collision meshes, ``[N, 3]`` (empty if unknown)."""
        if self._fingers is not None:
            return self._fingers
        if self._finger_local is None:
            from mani_skill.utils.geometry.trimesh_utils import get_component_mesh

            self._finger_local = []
            for link in self._finger_links:
                mesh = get_component_mesh(link._objs[0], to_world_frame=False)
                if mesh is not None:
                    self._finger_local.append((link, np.asarray(mesh.vertices, dtype=np.float64)))
        pts = []
        for link, local in self._finger_local:
            m = matrix_of(link)
            pts.append(local @ m[:3, :3].T + m[:3, 3])
        self._fingers = np.concatenate(pts) if pts else np.zeros((0, 3))
        return self._fingers

    def tip_offset(self, depth: float = 0.005) -> np.ndarray:
        """Vector from the TCP to the centre of the lowest finger points (within ``depth`` of the lowest).

        Fetch's TCP is its ``gripper_link`` (the palm), ~3 cm above the finger tips at the table pose; Panda's
        and xArm6's TCPs sit between the tips. Servoing ``tcp + tip_offset`` treats all three alike.
        """
        pts = self.finger_points()
        p, _ = self.tcp_pose()
        if len(pts) == 0:
            return np.zeros(3)
        low = pts[pts[:, 2] <= pts[:, 2].min() + depth]
        return low.mean(axis=0) - p

    def grasp_offset(self) -> np.ndarray:
        """Vector from the TCP to the centre of the finger meshes (the point a grasp closes on)."""
        pts = self.finger_points()
        p, _ = self.tcp_pose()
        return pts.mean(axis=0) - p if len(pts) else np.zeros(3)

    def root_rotation(self) -> np.ndarray:
        """World-from-root rotation of the EE controller's frame (3x3); constant for a fixed base."""
        if self._root_rot is None:
            self._root_rot = matrix_of(self.arm.root_link)[:3, :3]
        return self._root_rot

    # --- actions ---------------------------------------------------------------------------------------
    def zero(self) -> np.ndarray:
        return np.zeros(self.dim, dtype=np.float32)

    def arm_action(
        self,
        target_p: np.ndarray,
        target_q: np.ndarray | None = None,
        gain: float = 2.0,
        max_step: float | None = None,
        rot_gain: float = 1.5,
    ) -> np.ndarray:
        """The 6 normalised arm numbers that move the TCP towards ``target_p`` (and ``target_q``).

        ``gain`` compensates the ~1/3 of a move the arm covers per step; ``max_step`` (m) caps the commanded
        translation (slow, careful phases). The direction is kept when a component saturates.
        """
        p, q = self.tcp_pose()
        r_world_root = self.root_rotation()
        delta = gain * (np.asarray(target_p, dtype=np.float64) - p)
        if max_step is not None:
            n = np.linalg.norm(delta)
            if n > max_step:
                delta *= max_step / n
        a_pos = r_world_root.T @ delta / self.pos_bound
        m = np.max(np.abs(a_pos))
        if m > 1.0:
            a_pos /= m
        a_rot = np.zeros(3)
        if target_q is not None:
            w_root = r_world_root.T @ rotation_vector(q, np.asarray(target_q, dtype=np.float64))
            a_rot = rot_gain * w_root / self.rot_scale
            n = np.linalg.norm(a_rot)
            if n > 1.0:
                a_rot /= n
        return np.concatenate([a_pos, a_rot])

    def action(
        self,
        arm: np.ndarray | None = None,
        gripper: float | None = None,
        base: np.ndarray | None = None,
    ) -> np.ndarray:
        """Assemble the full raw action: arm (6), gripper (raw value), base (forward, turn); rest zero."""
        out = self.zero()
        if arm is not None:
            out[self.slices["arm"]] = arm
        if gripper is not None and self.gripper_key is not None:
            out[self.slices[self.gripper_key]] = gripper
        if base is not None and self.has_base:
            out[self.slices["base"]] = base
        return out
