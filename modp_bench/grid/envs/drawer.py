"""ModpDrawer-v1: open the drawer of a procedural cabinet (paper environments epsilon1..epsilon3).

PartNet-Mobility (which ManiSkill's OpenCabinetDrawer-v1 needs) cannot be downloaded here, so the cabinet is
built from box primitives with ``scene.create_articulation_builder()``: a fixed carcass (5 panels, 2 cm walls,
6 mm gap around the drawer, plinth to the floor) and a drawer tray on a prismatic joint ``[0, travel]`` with a bar
handle on two posts or a knob. Observation, reward and success follow OpenCabinetDrawer-v1 (success at 90 % of the
travel, as its docstring says; its code uses 75 %).

World frame: the robot's base is at the origin facing +x, the floor is z = 0. The closed handle sits at
``(handle_distance, 0, handle_height)`` (per robot family, :data:`PLACEMENTS`), the cabinet is yawed by
``yaw_deg`` about the closed handle, and each episode jitters the cabinet by up to ``pos_jitter`` m in x/y and
``yaw_jitter_deg`` degrees. Fixed arms start from an IK-found "ready" pose (gripper ``READY_STANDOFF`` in front of
the handle, approaching along the drawer axis, fingers closing vertically); their rest poses would put the gripper
inside the cabinet.

Privileged state for scripted experts (all world frame, batched ``[num_envs, ...]`` tensors):
:meth:`ModpDrawerEnv.handle_pose`, :meth:`~ModpDrawerEnv.handle_pos`, :meth:`~ModpDrawerEnv.drawer_axis`,
:meth:`~ModpDrawerEnv.drawer_qpos`, :meth:`~ModpDrawerEnv.drawer_qvel`, :meth:`~ModpDrawerEnv.open_fraction`,
:meth:`~ModpDrawerEnv.grasp_pose`; attributes ``travel``, ``target_qpos``, ``style``, ``ready_qpos``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import sapien
import sapien.render
import torch
from mani_skill.agents.registration import REGISTERED_AGENTS
from mani_skill.agents.robots.fetch import FETCH_WHEELS_COLLISION_BIT
from mani_skill.agents.robots.panda import Panda
from mani_skill.agents.robots.xarm6.xarm6_robotiq import XArm6Robotiq
from mani_skill.envs.sapien_env import BaseEnv
from mani_skill.sensors.camera import CameraConfig
from mani_skill.utils import sapien_utils
from mani_skill.utils.building.ground import build_ground
from mani_skill.utils.registration import register_env
from mani_skill.utils.structs import Articulation, Link, Pose

from ..agents import SUPPORTED_ROBOTS, is_fetch
from ..families import TCP_AXES

#: Shared by every cabinet link and the ground: no drawer/carcass/floor contacts (as OpenCabinetDrawer-v1).
CABINET_COLLISION_BIT = 29

WALL = 0.02  # carcass wall thickness (m)
GAP = 0.006  # clearance between drawer and carcass (m)
TRAY = 0.01  # drawer tray wall thickness (m)
FRONT = 0.015  # drawer front panel thickness (m)
PROUD = 0.045  # how far the handle stands off the drawer front (m)
BAR = 0.012  # bar handle cross-section (m)
KNOB = (0.02, 0.03, 0.03)  # knob depth (x), width (y), height (z) (m)
READY_STANDOFF = 0.12  # TCP distance in front of the handle in the ready pose (m)


@dataclass(frozen=True)
class DrawerStyle:
    """Drawer geometry (metres): outer width (y), height (z), depth (x), handle type, bar length, travel."""

    name: str
    width: float
    height: float
    depth: float
    handle: str  # "bar" | "knob"
    bar_length: float
    travel: float

    @property
    def grip_local(self) -> np.ndarray:
        """Grip point of the handle in the drawer frame (x out of the front, origin at the front's centre)."""
        x = PROUD - BAR / 2 if self.handle == "bar" else PROUD - KNOB[0] / 2
        return np.array([x, 0.0, 0.0])


STYLES: dict[str, DrawerStyle] = {
    "A": DrawerStyle("A", width=0.44, height=0.14, depth=0.32, handle="bar", bar_length=0.22, travel=0.22),
    "B": DrawerStyle("B", width=0.20, height=0.10, depth=0.22, handle="knob", bar_length=0.0, travel=0.15),
    "C": DrawerStyle("C", width=0.32, height=0.12, depth=0.28, handle="bar", bar_length=0.16, travel=0.18),
}

#: Closed-handle placement per robot family: (distance from the robot base along +x, height above the floor), m.
PLACEMENTS: dict[str, tuple[float, float]] = {"panda": (0.62, 0.60), "xarm6": (0.58, 0.36), "fetch": (0.88, 0.75)}

#: Fetch start pose: torso up (0.386 m), arm folded, gripper open.
FETCH_QPOS = np.array(
    [0, 0, 0, 0.386, 0, 0, 0, -np.pi / 4, 0, np.pi / 4, 0, np.pi / 3, 0, 0.05, 0.05], dtype=np.float32
)

_READY_CACHE: dict[tuple, np.ndarray] = {}


def robot_family(robot_uid: str) -> str:
    """``fetch`` | ``xarm6`` | ``panda`` for a registered uid (variants resolve to their base family)."""
    if is_fetch(robot_uid):
        return "fetch"
    spec = REGISTERED_AGENTS.get(robot_uid)
    if spec is not None and issubclass(spec.agent_cls, XArm6Robotiq):
        return "xarm6"
    if spec is not None and issubclass(spec.agent_cls, Panda):
        return "panda"
    raise ValueError(f"ModpDrawer-v1 supports Fetch-family, xarm6_robotiq and panda robots, not {robot_uid!r}")


def _grasp_rotation(family: str, approach: np.ndarray, closing: np.ndarray) -> np.ndarray:
    """World rotation of the TCP whose approach / closing axes point along the given world directions."""
    a_loc, c_loc = (np.asarray(v, float) for v in TCP_AXES[family])
    approach = approach / np.linalg.norm(approach)
    closing = closing - approach * (closing @ approach)
    closing /= np.linalg.norm(closing)
    world = np.stack([approach, closing, np.cross(approach, closing)], axis=1)
    local = np.stack([a_loc, c_loc, np.cross(a_loc, c_loc)], axis=1)
    return world @ local.T


def _yaw_quat(yaw: float) -> np.ndarray:
    return np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])


def _mat_to_quat(rot: np.ndarray) -> np.ndarray:
    from transforms3d.quaternions import mat2quat

    return np.asarray(mat2quat(rot), dtype=np.float64)


@register_env("ModpDrawer-v1", max_episode_steps=100)
class ModpDrawerEnv(BaseEnv):
    """Open the drawer of a procedural cabinet to at least 90 % of its travel and leave it at rest.

    **Success**: drawer joint position >= 0.9 * travel and |drawer joint velocity| <= ``static_qvel`` m/s.
    **Reward** (dense, as OpenCabinetDrawer-v1): reach (1 - tanh(5 d)) until the drawer moves, then
    2 * opened fraction of the target; 3 once open enough; 5 on success. ``normalized_dense`` divides by 5.
    **Observation** ``extra`` (env part, 11 numbers for every robot): ``handle_pos`` (3), ``tcp_to_handle_pos``
    (3), ``drawer_qpos`` (1), ``open_frac`` (1, qpos / travel), ``drawer_axis`` (3, opening direction).

    kwargs: ``style`` (A/B/C, :data:`STYLES`), ``yaw_deg`` (cabinet yaw about the closed handle; positive turns
    its front towards -y), ``pos_jitter`` (m), ``yaw_jitter_deg``, ``handle_distance`` / ``handle_height``
    (override :data:`PLACEMENTS`), ``joint_damping`` (N s/m) / ``joint_friction`` (N) of the drawer joint,
    ``xarm6_gripper_force_limit`` (the stock 0.1 cannot pull a drawer; applied to xarm6 in this env only).
    """

    SUPPORTED_ROBOTS = SUPPORTED_ROBOTS
    success_frac = 0.9
    static_qvel = 0.05

    def __init__(
        self,
        *args: Any,
        robot_uids: str = "panda",
        style: str = "A",
        yaw_deg: float = 0.0,
        pos_jitter: float = 0.02,
        yaw_jitter_deg: float = 4.0,
        handle_distance: float | None = None,
        handle_height: float | None = None,
        joint_damping: float = 5.0,
        joint_friction: float = 0.0,
        xarm6_gripper_force_limit: float = 1.0,
        robot_init_qpos_noise: float = 0.02,
        **kwargs: Any,
    ) -> None:
        if str(style) not in STYLES:
            raise ValueError(f"unknown drawer style {style!r} (known: {', '.join(STYLES)})")
        if pos_jitter < 0 or yaw_jitter_deg < 0:
            raise ValueError("pos_jitter and yaw_jitter_deg must be >= 0")
        self.style = STYLES[str(style)]
        self.travel = self.style.travel
        self.target_qpos = self.success_frac * self.travel
        self.yaw = math.radians(float(yaw_deg))
        self.pos_jitter = float(pos_jitter)
        self.yaw_jitter = math.radians(float(yaw_jitter_deg))
        self.family = robot_family(robot_uids)
        dist, height = PLACEMENTS[self.family]
        self.handle_distance = float(dist if handle_distance is None else handle_distance)
        self.handle_height = float(height if handle_height is None else handle_height)
        if self.handle_height < self.style.height / 2 + GAP + WALL:
            raise ValueError(f"handle_height {self.handle_height} leaves no room for the cabinet below the handle")
        self.joint_damping = float(joint_damping)
        self.joint_friction = float(joint_friction)
        self.xarm6_gripper_force_limit = float(xarm6_gripper_force_limit)
        self.robot_init_qpos_noise = float(robot_init_qpos_noise)
        self.ready_qpos: np.ndarray | None = None
        super().__init__(*args, robot_uids=robot_uids, **kwargs)

    # ------------------------------------------------------------------ scene
    @property
    def _default_sensor_configs(self) -> list:
        return []

    @property
    def _default_human_render_camera_configs(self) -> CameraConfig:
        target = [self.handle_distance, 0.0, self.handle_height]
        eye = [self.handle_distance - 1.0, -1.0, self.handle_height + 0.8]
        return CameraConfig("render_camera", sapien_utils.look_at(eye, target), 512, 512, 1, 0.01, 100)

    def _load_agent(self, options: dict) -> None:
        super()._load_agent(options, sapien.Pose(p=[0, 0, 0]))
        if self.family == "xarm6":
            # Stock force limit 0.1 (~1.7 N per pad) lets the drawer slip out of the grasp (docs/grid.md).
            for ctrl in self.agent.controllers.values():
                sub = getattr(ctrl, "controllers", {}).get("gripper_active")
                if sub is not None:
                    sub.config.force_limit = self.xarm6_gripper_force_limit
                    sub.set_drive_property()

    def nominal_root_pose(self, dx: float = 0.0, dy: float = 0.0, dyaw: float = 0.0) -> sapien.Pose:
        """Pose of the cabinet frame (x out of the drawer front, origin at the closed front's centre) for a
        closed handle at ``(handle_distance + dx, dy, handle_height)`` and yaw ``yaw + dyaw``."""
        yaw = self.yaw + dyaw
        q = _yaw_quat(math.pi + yaw)
        rot = sapien.Pose(q=q).to_transformation_matrix()[:3, :3]
        handle = np.array([self.handle_distance + dx, dy, self.handle_height])
        return sapien.Pose(p=handle - rot @ self.style.grip_local, q=q)

    def _load_scene(self, options: dict) -> None:
        self.ground = build_ground(self.scene)
        self.ground.set_collision_group_bit(group=2, bit_idx=CABINET_COLLISION_BIT, bit=1)
        if self.family == "fetch":
            self.ground.set_collision_group_bit(group=2, bit_idx=FETCH_WHEELS_COLLISION_BIT, bit=1)
        self.cabinet = self._build_cabinet()
        self.drawer_link: Link = self.cabinet.links_map["drawer"]
        for link in self.cabinet.links:
            link.set_collision_group_bit(group=2, bit_idx=CABINET_COLLISION_BIT, bit=1)
        for joint in self.cabinet.active_joints:
            joint.set_friction(self.joint_friction)
        self._grip_local = torch.tensor(self.style.grip_local, dtype=torch.float32, device=self.device)

    def _build_cabinet(self) -> Articulation:
        s = self.style
        wood = sapien.render.RenderMaterial(base_color=[0.55, 0.42, 0.30, 1.0])
        tray_mat = sapien.render.RenderMaterial(base_color=[0.80, 0.72, 0.58, 1.0])
        metal = sapien.render.RenderMaterial(base_color=[0.25, 0.25, 0.28, 1.0], metallic=0.8, roughness=0.3)

        def box(b, center, half, mat, density=300.0):
            b.add_box_collision(sapien.Pose(p=list(center)), list(half), density=density)
            b.add_box_visual(sapien.Pose(p=list(center)), list(half), material=mat)

        builder = self.scene.create_articulation_builder()
        builder.initial_pose = self.nominal_root_pose()
        carcass = builder.create_link_builder()
        carcass.set_name("carcass")
        hw, hh, d = s.width / 2 + GAP, s.height / 2 + GAP, s.depth + GAP  # inner half width/height, inner depth
        ow, oh, od = hw + WALL, hh + WALL, d + WALL  # outer
        box(carcass, (-od / 2, hw + WALL / 2, 0), (od / 2, WALL / 2, oh), wood)  # left/right walls
        box(carcass, (-od / 2, -hw - WALL / 2, 0), (od / 2, WALL / 2, oh), wood)
        box(carcass, (-od / 2, 0, hh + WALL / 2), (od / 2, hw, WALL / 2), wood)  # top / bottom
        box(carcass, (-od / 2, 0, -hh - WALL / 2), (od / 2, hw, WALL / 2), wood)
        box(carcass, (-d - WALL / 2, 0, 0), (WALL / 2, hw, hh), wood)  # back
        plinth = self.handle_height - oh  # from the floor to the carcass bottom
        if plinth > 1e-3:
            box(carcass, (-od / 2, 0, -oh - plinth / 2), (od / 2 - 0.01, ow - 0.01, plinth / 2), wood)

        drawer = builder.create_link_builder(carcass)
        drawer.set_name("drawer")
        drawer.set_joint_name("drawer_joint")
        drawer.set_joint_properties(
            "prismatic",
            limits=[[0.0, s.travel]],
            pose_in_parent=sapien.Pose(),
            pose_in_child=sapien.Pose(),
            friction=self.joint_friction,
            damping=self.joint_damping,
        )
        w, h = s.width / 2, s.height / 2
        box(drawer, (-FRONT / 2, 0, 0), (FRONT / 2, w, h), wood)  # front
        tray_d = s.depth - FRONT
        box(drawer, (-FRONT - tray_d / 2, 0, -h + TRAY / 2), (tray_d / 2, w, TRAY / 2), tray_mat)  # bottom
        box(drawer, (-FRONT - tray_d / 2, w - TRAY / 2, 0), (tray_d / 2, TRAY / 2, h), tray_mat)  # sides
        box(drawer, (-FRONT - tray_d / 2, -w + TRAY / 2, 0), (tray_d / 2, TRAY / 2, h), tray_mat)
        box(drawer, (-s.depth + TRAY / 2, 0, 0), (TRAY / 2, w - TRAY, h), tray_mat)  # back
        if s.handle == "bar":
            post_len = PROUD - BAR
            for y in (s.bar_length / 2 - 0.015, -(s.bar_length / 2 - 0.015)):
                box(drawer, (post_len / 2, y, 0), (post_len / 2, 0.005, 0.005), metal)
            box(drawer, (PROUD - BAR / 2, 0, 0), (BAR / 2, s.bar_length / 2, BAR / 2), metal)
        else:
            post_len = PROUD - KNOB[0]
            box(drawer, (post_len / 2, 0, 0), (post_len / 2, 0.006, 0.006), metal)
            box(drawer, (PROUD - KNOB[0] / 2, 0, 0), tuple(k / 2 for k in KNOB), metal)
        return builder.build(name="cabinet", fix_root_link=True)

    # ------------------------------------------------------------------ episodes
    def _initialize_episode(self, env_idx: torch.Tensor, options: dict) -> None:
        with torch.device(self.device):
            b = len(env_idx)
            rng = self._batched_episode_rng[env_idx]
            jit = rng.uniform(-1.0, 1.0, size=(3,)).reshape(b, 3)
            poses = [
                self.nominal_root_pose(j[0] * self.pos_jitter, j[1] * self.pos_jitter, j[2] * self.yaw_jitter)
                for j in jit
            ]
            p = torch.tensor(np.array([x.p for x in poses]), dtype=torch.float32)
            q = torch.tensor(np.array([x.q for x in poses]), dtype=torch.float32)
            self.cabinet.set_pose(Pose.create_from_pq(p=p, q=q))
            self.cabinet.set_qpos(torch.zeros((b, self.cabinet.max_dof)))
            self.cabinet.set_qvel(torch.zeros((b, self.cabinet.max_dof)))

            if self.ready_qpos is None:
                self.ready_qpos = self._find_ready_qpos()
            qpos = np.repeat(self.ready_qpos[None], b, axis=0)
            arm = self.agent.controller.controllers["arm"].active_joint_indices.cpu().numpy()
            qpos[:, arm] += rng.normal(0.0, 1.0, size=(len(arm),)).reshape(b, -1) * self.robot_init_qpos_noise
            self.agent.reset(torch.tensor(qpos, dtype=torch.float32))
            self.agent.robot.set_pose(sapien.Pose())

    def _base_qpos(self) -> np.ndarray:
        if self.family == "fetch":
            return FETCH_QPOS.copy()
        q = np.asarray(self.agent.keyframes["rest"].qpos, dtype=np.float32).copy()
        if self.family == "panda":
            q[-2:] = 0.04  # open fingers
        return q

    def _ready_target(self, pitch: float) -> sapien.Pose:
        """World TCP pose ``READY_STANDOFF`` in front of the nominal closed handle, approaching along the
        drawer axis tilted ``pitch`` rad downwards, fingers closing (about) vertically."""
        root = self.nominal_root_pose()
        rot = root.to_transformation_matrix()[:3, :3]
        axis = rot[:, 0]  # opening direction (towards the robot)
        handle = root.p + rot @ self.style.grip_local
        approach = -axis * math.cos(pitch) + np.array([0, 0, -math.sin(pitch)])
        rmat = _grasp_rotation(self.family, approach, np.array([0.0, 0.0, 1.0]))
        return sapien.Pose(p=handle - approach * READY_STANDOFF, q=_mat_to_quat(rmat))

    def _find_ready_qpos(self) -> np.ndarray:
        """IK (the arm controller's pinocchio model) for the ready pose; cached per robot and cabinet layout."""
        key = (
            self.robot_uids,
            tuple(sorted(getattr(self.agent, "joint_limits", {}).items())),
            self.style.name,
            round(self.yaw, 6),
            self.handle_distance,
            self.handle_height,
        )
        if key in _READY_CACHE:
            return _READY_CACHE[key].copy()
        base = self._base_qpos()
        robot = self.agent.robot
        ctrl = self.agent.controller.controllers["arm"]
        arm = ctrl.active_joint_indices.cpu().numpy()
        limits = robot.get_qlimits()[0].cpu().numpy()
        best, best_err = base, math.inf
        for pitch_deg in (0.0, 10.0, 20.0, 30.0):
            target = self._ready_target(math.radians(pitch_deg))
            robot.set_qpos(torch.tensor(base[None]))
            root = ctrl.root_link.pose.sp
            sol = ctrl.kinematics.compute_ik(Pose.create(root.inv() * target), q0=robot.get_qpos())
            if sol is None:
                continue
            sol = sol[0].cpu().numpy()
            # The IK may return an equivalent angle 2*pi away (xArm6 joints span +-2*pi): take the nearest one.
            wrapped = base[arm] + (sol - base[arm] + math.pi) % (2 * math.pi) - math.pi
            inside = (wrapped >= limits[arm, 0]) & (wrapped <= limits[arm, 1])
            q = base.copy()
            q[arm] = np.clip(np.where(inside, wrapped, sol), limits[arm, 0], limits[arm, 1])
            robot.set_qpos(torch.tensor(q[None]))
            tcp = self.agent.tcp.pose.sp
            err = float(np.linalg.norm(tcp.p - target.p))
            if err < best_err:
                best, best_err = q, err
            if err < 0.01:
                break
        if best_err > 0.03:
            raise RuntimeError(
                f"no ready pose for {self.robot_uids} in ModpDrawer-v1 style {self.style.name}: "
                f"IK misses by {best_err:.3f} m (change handle_distance / handle_height)"
            )
        _READY_CACHE[key] = best.copy()
        return best

    # ------------------------------------------------------------------ privileged state (experts)
    def handle_pose(self) -> Pose:
        """World pose of the handle's grip point; its x axis is the drawer's opening direction, z is up."""
        return self.drawer_link.pose * Pose.create_from_pq(p=self._grip_local)

    def handle_pos(self) -> torch.Tensor:
        """World position ``[b, 3]`` of the handle's grip point (bar centre / knob centre)."""
        return self.handle_pose().p

    def drawer_axis(self) -> torch.Tensor:
        """Unit world direction ``[b, 3]`` in which the drawer opens (out of the cabinet front)."""
        m = self.cabinet.root.pose.to_transformation_matrix()
        return m[:, :3, 0]

    def drawer_qpos(self) -> torch.Tensor:
        """Drawer joint position ``[b]`` in metres (0 closed, ``travel`` fully open)."""
        return self.cabinet.get_qpos()[:, 0]

    def drawer_qvel(self) -> torch.Tensor:
        """Drawer joint velocity ``[b]`` in m/s."""
        return self.cabinet.get_qvel()[:, 0]

    def open_fraction(self) -> torch.Tensor:
        """Opened fraction of the travel ``[b]`` (success needs >= ``success_frac`` = 0.9)."""
        return self.drawer_qpos() / self.travel

    def grasp_pose(self, standoff: float = 0.0, pitch_deg: float = 0.0) -> Pose:
        """World TCP pose for grasping the handle: TCP ``standoff`` m in front of the grip point along the drawer
        axis, approaching the cabinet (tilted ``pitch_deg`` downwards), fingers closing vertically (across the
        bar / over the knob's top and bottom). Uses this robot's TCP axis convention (:data:`TCP_AXES`)."""
        handle = self.handle_pos().cpu().numpy()
        axis = self.drawer_axis().cpu().numpy()
        ps, qs = [], []
        for h, ax in zip(handle, axis, strict=True):
            pitch = math.radians(pitch_deg)
            approach = -ax * math.cos(pitch) + np.array([0, 0, -math.sin(pitch)])
            rmat = _grasp_rotation(self.family, approach, np.array([0.0, 0.0, 1.0]))
            ps.append(h - approach * standoff)
            qs.append(_mat_to_quat(rmat))
        return Pose.create_from_pq(
            p=torch.tensor(np.array(ps), dtype=torch.float32, device=self.device),
            q=torch.tensor(np.array(qs), dtype=torch.float32, device=self.device),
        )

    # ------------------------------------------------------------------ task
    def evaluate(self) -> dict:
        qpos = self.drawer_qpos()
        open_enough = qpos >= self.target_qpos
        static = self.drawer_qvel().abs() <= self.static_qvel
        return {
            "success": open_enough & static,
            "open_enough": open_enough,
            "open_frac": qpos / self.travel,
            "handle_pos": self.handle_pos(),
        }

    def _get_obs_extra(self, info: dict) -> dict:
        obs = dict(tcp_pose=self.agent.tcp.pose.raw_pose)
        if self.obs_mode_struct.use_state:
            handle = info["handle_pos"]
            obs.update(
                handle_pos=handle,
                tcp_to_handle_pos=handle - self.agent.tcp.pose.p,
                drawer_qpos=self.drawer_qpos()[:, None],
                open_frac=info["open_frac"][:, None],
                drawer_axis=self.drawer_axis(),
            )
        return obs

    def compute_dense_reward(self, obs: Any, action: torch.Tensor, info: dict) -> torch.Tensor:
        dist = torch.linalg.norm(self.agent.tcp.pose.p - info["handle_pos"], axis=1)
        reaching = 1 - torch.tanh(5 * dist)
        left = (self.target_qpos - self.drawer_qpos()) / self.target_qpos
        open_reward = 2 * (1 - left)
        reaching[left < 0.999] = 2  # once the drawer moves, reaching is no longer rewarded
        open_reward[info["open_enough"]] = 3
        reward = reaching + open_reward
        reward[info["success"]] = 5.0
        return reward

    def compute_normalized_dense_reward(self, obs: Any, action: torch.Tensor, info: dict) -> torch.Tensor:
        return self.compute_dense_reward(obs, action, info) / 5.0
