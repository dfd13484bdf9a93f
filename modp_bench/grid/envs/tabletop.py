"""ModpPushCube-v1 / ModpPlaceSphere-v1: ManiSkill's PushCube-v1 / PlaceSphere-v1 for every grid robot.

Upstream ``TableSceneBuilder`` places Fetch only when the uid is the literal ``"fetch"``; a variant uid
(``fetch_a1`` ...) would be left at the origin, inside the table. These subclasses place every Fetch-family
robot like ``fetch`` (base at ``fetch_base_x``, torso up, wheels' collision bit on the ground) and, because
Fetch's reach at table height ends near x = +0.05 (docs/grid.md), shift the objects' spawn region by
``fetch_workspace_dx`` towards a Fetch-family robot. Success tests, rewards and observations are upstream's, but
for PlaceSphere's grasp flag in an episode's first observation (:meth:`ModpPlaceSphereEnv.evaluate`).
"""

from __future__ import annotations

import numpy as np
import sapien
import torch
from mani_skill.agents.robots.fetch import FETCH_WHEELS_COLLISION_BIT
from mani_skill.envs.sapien_env import BaseEnv
from mani_skill.envs.tasks.tabletop.place_sphere import PlaceSphereEnv
from mani_skill.envs.tasks.tabletop.push_cube import PushCubeEnv
from mani_skill.utils.registration import register_env
from mani_skill.utils.structs import Pose

from ..agents import SUPPORTED_ROBOTS, is_fetch

#: Fetch's table pose upstream: torso up (0.386), arm folded above the table.
FETCH_TABLE_QPOS = np.array(
    [0, 0, 0, 0.386, 0, 0, 0, -np.pi / 4, 0, np.pi / 4, 0, np.pi / 3, 0, 0.015, 0.015], dtype=np.float32
)


class _GridTabletopMixin:
    """Shared kwargs: ``fetch_base_x`` (m, world x of Fetch's base) and ``fetch_workspace_dx`` (m, added to the
    x of every spawned object and goal when the robot is Fetch-family; 0 = upstream spawn region). The defaults
    (PushCube -0.15, PlaceSphere -0.08) were chosen with the grid's experts: docs/grid.md."""

    SUPPORTED_ROBOTS = SUPPORTED_ROBOTS

    def _grid_init(self, fetch_base_x: float, fetch_workspace_dx: float) -> None:
        self.fetch_base_x = float(fetch_base_x)
        self.fetch_workspace_dx = float(fetch_workspace_dx)

    @property
    def workspace_dx(self) -> float:
        """The spawn-region shift in x applied in this env (0 unless the robot is Fetch-family)."""
        return self.fetch_workspace_dx if is_fetch(self.robot_uids) else 0.0

    def _load_agent(self, options: dict) -> None:
        x = self.fetch_base_x if is_fetch(self.robot_uids) else -0.615
        BaseEnv._load_agent(self, options, sapien.Pose(p=[x, 0, 0]))

    def _place_robot_and_shift(self, actors: list) -> None:
        """After upstream's episode init: place a Fetch-family robot (upstream's ``TableSceneBuilder`` does
        nothing for a uid other than the literal ``fetch``) and shift the spawned objects by ``workspace_dx``."""
        if is_fetch(self.robot_uids):
            scene = self.table_scene
            self.agent.reset(torch.as_tensor(FETCH_TABLE_QPOS))
            self.agent.robot.set_pose(sapien.Pose([self.fetch_base_x, 0, -scene.table_height]))
            scene.ground.set_collision_group_bit(group=2, bit_idx=FETCH_WHEELS_COLLISION_BIT, bit=1)
        dx = self.workspace_dx
        if dx != 0.0:
            for actor in actors:
                pose = actor.pose
                p = pose.p.clone()
                p[:, 0] += dx
                actor.set_pose(Pose.create_from_pq(p=p, q=pose.q))


@register_env("ModpPushCube-v1", max_episode_steps=100)
class ModpPushCubeEnv(_GridTabletopMixin, PushCubeEnv):
    """PushCube-v1 (push the cube into the goal region 0.2 m in +x) for every grid robot.

    Success (upstream): cube xy within 0.1 m of the goal and the cube on the table.
    """

    def __init__(self, *args, fetch_base_x: float = -1.05, fetch_workspace_dx: float = -0.15, **kwargs) -> None:
        self._grid_init(fetch_base_x, fetch_workspace_dx)
        super().__init__(*args, **kwargs)

    def _initialize_episode(self, env_idx: torch.Tensor, options: dict) -> None:
        super()._initialize_episode(env_idx, options)
        self._place_robot_and_shift([self.obj, self.goal_region])


@register_env("ModpPlaceSphere-v1", max_episode_steps=100)
class ModpPlaceSphereEnv(_GridTabletopMixin, PlaceSphereEnv):
    """PlaceSphere-v1 (put the sphere into the shallow bin and let go) for every grid robot.

    Success (upstream): sphere on the bin, static, not grasped.
    """

    def __init__(self, *args, fetch_base_x: float = -1.05, fetch_workspace_dx: float = -0.08, **kwargs) -> None:
        self._grid_init(fetch_base_x, fetch_workspace_dx)
        super().__init__(*args, **kwargs)

    def _initialize_episode(self, env_idx: torch.Tensor, options: dict) -> None:
        super()._initialize_episode(env_idx, options)
        self._place_robot_and_shift([self.obj, self.bin])

    def evaluate(self) -> dict:
        """Upstream's, except that no episode starts with the sphere grasped. ``agent.is_grasping`` reads the
        contacts of the last physics step, which right after a reset are the previous episode's (the CPU sim
        keeps them until the next step): a reused env whose last episode ended holding the sphere reported
        ``is_grasped`` 1 in its reset observation where a fresh env reports 0, so the first observation of an
        episode depended on the episodes the env had run before (tests/test_lockstep.py)."""
        info = super().evaluate()
        info["is_obj_grasped"] = info["is_obj_grasped"] & (self.elapsed_steps > 0)
        return info
