"""Facts about the grid's robot families that the code reads without building a simulator.

Measured from the URDFs and the ``pd_ee_delta_pose`` controllers of ManiSkill 3.0.1 (docs/interface.md).
"""

from __future__ import annotations

from dataclasses import dataclass

Axis = tuple[float, float, float]

#: TCP-frame axes per family: (approach axis, closing axis) as local unit vectors (panda_hand_tcp and xarm6
#: "eef" approach along local z, Fetch's gripper_link along local x; fingers along y).
TCP_AXES: dict[str, tuple[Axis, Axis]] = {
    "panda": ((0, 0, 1), (0, 1, 0)),
    "xarm6": ((0, 0, 1), (0, 1, 0)),
    "fetch": ((1, 0, 0), (0, 1, 0)),
}


@dataclass(frozen=True)
class Gripper:
    """Where a family's gripper lives in ``qpos`` and in the action.

    ``qpos`` indices of the finger joints and the joint value when fully open and closed; ``action`` index of
    the gripper entry; ``action_open`` / ``action_closed``: the raw action that opens / closes it (Panda and
    Fetch take a normalised target, +1 open; xArm6 an absolute knuckle target, 0 open, 0.81 closed).
    """

    qpos: tuple[int, ...]
    q_open: float
    q_closed: float
    action: int
    action_open: float
    action_closed: float


GRIPPERS: dict[str, Gripper] = {
    "panda": Gripper(qpos=(7, 8), q_open=0.04, q_closed=0.0, action=6, action_open=1.0, action_closed=-1.0),
    "xarm6": Gripper(qpos=(6,), q_open=0.0, q_closed=0.81, action=6, action_open=0.0, action_closed=0.81),
    "fetch": Gripper(qpos=(13, 14), q_open=0.05, q_closed=0.0, action=6, action_open=1.0, action_closed=-1.0),
}

#: ``qpos`` index of the base's yaw joint of mobile families (Fetch: root_x, root_y, root_z_rotation first).
BASE_YAW_QPOS: dict[str, int] = {"fetch": 2}

#: Action entries every family shares in ``pd_ee_delta_pose``: 3 TCP translation + 3 rotation deltas (root
#: frame, bounds +-0.1 m / rad on every robot) and the gripper.
SHARED_ACTION_DIM = 7
