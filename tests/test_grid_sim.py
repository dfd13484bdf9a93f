"""The 25 grid cells in the simulator: build/reset/step, obs split, joint limits, placement, drawer physics."""

from __future__ import annotations

import json

import numpy as np
import pytest
import sapien
import torch

from modp_bench.grid.config import cell_key, load_grid

pytestmark = pytest.mark.sim

GRID = load_grid()
CELLS = GRID.cells
_MEASURED: dict[str, dict] = {}


@pytest.fixture(scope="module")
def make():
    from modp_bench.grid import make as make_module
    from modp_bench.grid.show import _quiet

    _quiet()
    return make_module


@pytest.mark.parametrize(("agent", "env"), CELLS, ids=[cell_key(a, e) for a, e in CELLS])
def test_cell_builds_resets_and_steps(make, agent, env):
    e = make.make_cell_env(GRID, agent, env)
    try:
        u = e.unwrapped
        assert u.robot_uids == GRID.agents[agent].robot_uid
        assert u.agent.control_mode == GRID.control_mode
        assert e._max_episode_steps == GRID.envs[env].max_episode_steps  # ManiSkill TimeLimitWrapper
        obs, _ = e.reset(seed=3)
        a_vec, e_vec = make.split_obs(obs)
        dims = make.measure_cell(e, obs)
        assert dims["action"] == (12 if GRID.agents[agent].family == "fetch" else 7)
        e.action_space.seed(0)
        for _ in range(3):
            obs, reward, terminated, truncated, info = e.step(e.action_space.sample())
            a2, e2 = make.split_obs(obs)
            assert a2.shape == a_vec.shape and e2.shape == e_vec.shape
            assert np.isfinite(a2).all() and np.isfinite(e2).all() and "success" in info
        _MEASURED[cell_key(agent, env)] = dims
    finally:
        e.close()


def test_obs_split_sizes_depend_only_on_agent_or_env(make):
    """Agent part: qpos + qvel + tcp_pose of the robot; env part: the same keys and sizes for every robot."""
    for a, e in CELLS:
        if cell_key(a, e) not in _MEASURED:  # run on its own: measure the missing cells
            _MEASURED[cell_key(a, e)] = make.cell_info(GRID, a, e)
    for a in GRID.agents:
        layouts = {json.dumps(_MEASURED[cell_key(a, e)]["layout"]["agent"]) for e in GRID.envs}
        assert len(layouts) == 1, (a, layouts)
        keys = [k for k, _ in _MEASURED[cell_key(a, "e1")]["layout"]["agent"]]
        assert keys == ["qpos", "qvel", "tcp_pose"]
    for e in GRID.envs:
        layouts = {json.dumps(_MEASURED[cell_key(a, e)]["layout"]["env"]) for a in GRID.agents}
        assert len(layouts) == 1, (e, layouts)
    # agents of one family share a layout; different families differ (so the stems really are per agent)
    assert len({_MEASURED[cell_key(a, "e4")]["agent_obs"] for a in ("a1", "a4", "a5")}) == 3


# ---------------------------------------------------------------------------------------- joint limits
#: Arm joints driven past a bound, with the direction: these reach their bounds before the arm touches anything.
DRIVEN = {"shoulder_pan_joint": +1.0, "shoulder_lift_joint": -1.0, "wrist_flex_joint": +1.0}


def _drive_to_bounds(make, agent: str, steps: int = 45) -> dict[str, float]:
    """Command :data:`DRIVEN` with full-scale pd_joint_delta_pos steps (target = q +- 0.1 rad each step, i.e.
    beyond the bound once there) and return where the physics stops each joint."""
    e = make.make_cell_env(GRID, agent, "e4", control_mode="pd_joint_delta_pos")
    try:
        e.reset(seed=0)
        u = e.unwrapped
        names = [j.name for j in u.agent.controller.controllers["arm"].joints]
        action = np.zeros(e.action_space.shape, np.float32)
        for joint, direction in DRIVEN.items():
            action[names.index(joint)] = direction
        for _ in range(steps):
            e.step(action)
        active = [j.name for j in u.agent.robot.get_active_joints()]
        return {j: float(u.agent.robot.get_qpos()[0, active.index(j)]) for j in DRIVEN}
    finally:
        e.close()


def test_joint_limits_read_back_from_articulation(make):
    from modp_bench.grid.agents import stock_joint_limits

    stock = stock_joint_limits("fetch")
    for agent in ("a1", "a3"):
        spec = GRID.agents[agent]
        e = make.make_cell_env(GRID, agent, "e4", control_mode="pd_joint_pos")
        try:
            e.reset(seed=0)
            robot = e.unwrapped.agent.robot
            joints = {j.name: j for j in robot.get_active_joints()}
            qlimits = robot.get_qlimits()[0].cpu().numpy()
            arm_names = [j.name for j in e.unwrapped.agent.controller.controllers["arm"].joints]
            low, high = e.action_space.low, e.action_space.high
            for name in ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_flex_joint", "wrist_flex_joint"):
                want = spec.joint_limits.get(name, stock[name])
                physx = joints[name]._objs[0].get_limits()[0]  # the PhysX joint itself
                np.testing.assert_allclose(physx, want, atol=1e-5)
                np.testing.assert_allclose(joints[name].limits.cpu().numpy()[0], want, atol=1e-5)
                np.testing.assert_allclose(qlimits[list(joints).index(name)], want, atol=1e-5)  # cache cleared
                i = arm_names.index(name)
                np.testing.assert_allclose([low[i], high[i]], want, atol=1e-5)  # pd_joint_pos action space
        finally:
            e.close()


def test_driving_beyond_narrowed_bound_stops_there(make):
    from modp_bench.grid.agents import stock_joint_limits

    stock = stock_joint_limits("fetch")
    narrow = GRID.agents["a3"].joint_limits
    got_a3, got_a1 = _drive_to_bounds(make, "a3"), _drive_to_bounds(make, "a1")
    for joint, direction in DRIVEN.items():
        side = 1 if direction > 0 else 0
        assert got_a3[joint] == pytest.approx(narrow[joint][side], abs=0.02), joint
        # the same command takes the stock variant to its URDF bound, beyond a3's: the narrowing is what stops a3
        assert got_a1[joint] == pytest.approx(stock[joint][side], abs=0.02), joint
        assert abs(got_a1[joint] - got_a3[joint]) > 0.2, joint


# ---------------------------------------------------------------------------------------- placement
def test_fetch_variants_placed_like_upstream_fetch(make):
    import gymnasium as gym

    ref = gym.make("PushCube-v1", robot_uids="fetch", num_envs=1, obs_mode="state_dict", control_mode=GRID.control_mode)
    ref.reset(seed=0)
    ref_p = ref.unwrapped.agent.robot.pose.p[0].numpy()
    ref_q = ref.unwrapped.agent.robot.get_qpos()[0].numpy()
    ref.close()
    cubes = []
    for agent in ("a2", "a5"):
        e = make.make_cell_env(GRID, agent, "e4")
        try:
            for seed in range(3):
                e.reset(seed=seed)
                u = e.unwrapped
                cubes.append((agent, float(u.obj.pose.p[0, 0]), u.fetch_workspace_dx))
                if agent == "a2":
                    np.testing.assert_allclose(u.agent.robot.pose.p[0].numpy(), ref_p, atol=1e-5)
                    # upstream's rest pose, clipped into a2's narrowed bounds (its wrist flex tops out at 0.95)
                    names = [j.name for j in u.agent.robot.get_active_joints()]
                    want = ref_q.copy()
                    for joint, (low, high) in GRID.agents["a2"].joint_limits.items():
                        i = names.index(joint)
                        want[i] = np.clip(want[i], low, high)
                    assert not np.allclose(want, ref_q)  # the clipping is exercised
                    np.testing.assert_allclose(u.agent.robot.get_qpos()[0].numpy(), want, atol=1e-4)
        finally:
            e.close()
    for agent, x, dx in cubes:
        assert dx < -0.05  # Fetch's objects spawn closer by default
        lo = -0.1 + (dx if agent == "a2" else 0.0)
        assert lo - 1e-6 <= x <= lo + 0.2 + 1e-6, (agent, x)


# ---------------------------------------------------------------------------------------- drawer
@pytest.fixture(scope="module")
def drawer(make):
    e = make.make_cell_env(GRID, "a5", "e1")
    yield e
    e.close()


def test_drawer_stays_closed_without_action(drawer):
    drawer.reset(seed=0)
    u = drawer.unwrapped
    action = np.zeros(drawer.action_space.shape, np.float32)
    for _ in range(25):
        _, _, _, _, info = drawer.step(action)
        assert not info["success"].item()
    assert abs(u.drawer_qpos().item()) < 1e-3


def test_drawer_success_needs_90_percent_and_rest(drawer):
    drawer.reset(seed=0)
    u = drawer.unwrapped
    joint = u.cabinet.active_joints[0]
    action = np.zeros(drawer.action_space.shape, np.float32)
    u.agent.robot.set_pose(sapien.Pose([-1.0, 0, 0]))  # out of the drawer's way (the ready pose is in front)
    joint.set_drive_properties(stiffness=400.0, damping=60.0)
    joint.set_drive_target(torch.tensor([0.6 * u.travel]))
    for _ in range(30):
        _, _, _, _, info = drawer.step(action)
    assert u.open_fraction().item() == pytest.approx(0.6, abs=0.03)
    assert not info["success"].item()  # at rest but not open enough
    joint.set_drive_target(torch.tensor([u.travel]))
    moving = []
    for _ in range(40):
        obs, reward, _, _, info = drawer.step(action)
        moving.append(bool(info["success"].item()))
    assert info["success"].item() and u.open_fraction().item() >= 0.9
    assert not moving[0]  # just after the new target the drawer is still moving (or not open enough)
    extra = obs["extra"]
    assert extra["open_frac"].item() == pytest.approx(u.open_fraction().item())
    np.testing.assert_allclose(extra["handle_pos"][0].numpy(), u.handle_pos()[0].numpy())
    assert reward.item() == pytest.approx(1.0)  # normalized dense reward at success
    joint.set_drive_properties(stiffness=0.0, damping=u.joint_damping)


def test_drawer_seeds_jitter_the_cabinet(drawer):
    u = drawer.unwrapped
    handles = []
    for seed in (0, 1, 0):
        drawer.reset(seed=seed)
        handles.append((u.handle_pos()[0].numpy().copy(), u.drawer_axis()[0].numpy().copy()))
    np.testing.assert_allclose(handles[0][0], handles[2][0])
    assert np.linalg.norm(handles[0][0] - handles[1][0]) > 1e-3
    for p, axis in handles:
        assert abs(p[0] - u.handle_distance) <= u.pos_jitter + 1e-6 and abs(p[2] - u.handle_height) < 1e-5
        assert axis[0] < -0.9 and abs(np.linalg.norm(axis) - 1) < 1e-5  # opens towards the robot


def test_xarm6_gripper_force_raised_in_drawer_cells_only(make):
    forces = {}
    for env in ("e1", "e4"):
        e = make.make_cell_env(GRID, "a4", env)
        try:
            ctrl = e.unwrapped.agent.controller.controllers["gripper_active"]
            forces[env] = float(ctrl.joints[0].force_limit[0])
        finally:
            e.close()
    assert forces["e1"] == pytest.approx(1.0) and forces["e4"] == pytest.approx(0.1)


def test_grid_cli_json_with_dims(make):
    from typer.testing import CliRunner

    from modp_bench.cli import app

    res = CliRunner().invoke(app, ["grid", "--json", "--check", "--cells", "a5:e4", "--steps", "2"])
    assert res.exit_code == 0, res.output
    payload = json.loads(res.stdout[res.stdout.index("{") :])
    cell = payload["cells"]["a5:e4"]
    assert cell["ok"] and (cell["agent_obs"], cell["env_obs"], cell["action"]) == (25, 10, 7)
    assert payload["check"] == {"cells": 1, "passed": 1, "failed": 0, "steps": 2}
