"""The observation / action interfaces (modp_bench/interface.py): what the shared interface computes, that it
shares stems, heads and normalisers as documented, and (sim) that it reads the same features from a live env
as from the recorded demonstrations."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from modp_bench.data.normalize import MIN_SCALE, MinMax, Normalizers, ZScore
from modp_bench.errors import BenchError
from modp_bench.interface import EE_HEAD, ROBOT_KEY, get_interface, quat_to_matrix

YAW = 0.3


def fake_obs(family: str, t: int = 4) -> dict:
    """Nested state_dict arrays of a PushCube cell: TCP rotated 90 deg about world z, cube 0.1 m ahead in +x."""
    n = {"panda": 9, "xarm6": 12, "fetch": 15}[family]
    qpos = np.zeros((t, n), np.float32)
    if family == "fetch":
        qpos[:, 2] = YAW
        qpos[:, 13:15] = 0.025  # half open
    elif family == "panda":
        qpos[:, 7:9] = 0.04  # open
    else:
        qpos[:, 6] = 0.81  # closed
    q = np.array([math.cos(math.pi / 4), 0, 0, math.sin(math.pi / 4)], np.float32)
    tcp = np.concatenate([np.tile([[0.1, 0.0, 0.2]], (t, 1)), np.tile(q, (t, 1))], 1).astype(np.float32)
    obj = np.concatenate([np.tile([[0.2, 0.0, 0.02]], (t, 1)), np.tile([1, 0, 0, 0], (t, 1))], 1).astype(np.float32)
    goal = np.tile([[0.4, 0.0, 0.0]], (t, 1)).astype(np.float32)
    return {
        "agent": {"qpos": qpos, "qvel": np.zeros_like(qpos)},
        "extra": {"tcp_pose": tcp, "goal_pos": goal, "obj_pose": obj},
    }


def test_per_agent_is_the_raw_split(grid) -> None:
    iface = get_interface("per-agent", grid)
    obs = fake_obs("panda")
    a, e = iface.encode_obs(obs, "a5", "e4")
    assert a.shape == (4, 9 + 9 + 7) and e.shape == (4, 3 + 7)
    acts = np.random.default_rng(0).uniform(-1, 1, (4, 7)).astype(np.float32)
    assert np.array_equal(iface.encode_actions(acts, "a5"), acts)
    assert iface.head_layout("a5", 7) == [("a5", 7)] and iface.agent_key("a5") == "a5"


def test_shared_features_are_in_the_base_frame(grid) -> None:
    iface = get_interface("shared", grid)
    a, e = iface.encode_obs(fake_obs("panda"), "a5", "e4")
    assert np.allclose(a[0, :3], [0, 0, 1], atol=1e-6)  # Panda approaches along local z: a turn about z keeps it
    assert np.allclose(a[0, 3:6], [-1, 0, 0], atol=1e-6)  # local y rotated +90 deg about z -> world -x
    assert a[0, 6] == pytest.approx(1.0)  # fully open
    assert np.allclose(e[0], [0.1, 0.0, -0.18, 0.2, 0.0, -0.02], atol=1e-6)  # tcp->cube, cube->goal
    # Fetch: the same world vectors seen from a base yawed by YAW
    a, e = iface.encode_obs(fake_obs("fetch"), "a1", "e4")
    c, s = math.cos(YAW), math.sin(YAW)
    assert np.allclose(e[0, :3], [c * 0.1, -s * 0.1, -0.18], atol=1e-6)
    assert a[0, 6] == pytest.approx(0.5)
    a, _ = iface.encode_obs(fake_obs("xarm6"), "a4", "e4")
    assert a[0, 6] == pytest.approx(0.0)  # closed


def test_shared_gripper_action_round_trip(grid) -> None:
    iface = get_interface("shared", grid)
    raw = np.zeros((3, 7), np.float32)
    raw[:, 6] = [0.0, 0.405, 0.81]  # xArm6: absolute target, 0 open
    enc = iface.encode_actions(raw, "a4")
    assert np.allclose(enc[:, 6], [1.0, 0.0, -1.0])  # canonical: +1 open
    assert np.allclose(iface.decode_actions(enc, "a4"), raw, atol=1e-6)
    panda = np.full((2, 7), 0.5, np.float32)
    assert np.array_equal(iface.encode_actions(panda, "a5"), panda)  # already +1 open


def test_shared_keys_pool_robots_and_drawers(grid) -> None:
    iface = get_interface("shared", grid)
    assert {iface.agent_key(a) for a in grid.agents} == {ROBOT_KEY}
    assert iface.env_key("e1") == iface.env_key("e2") == iface.env_key("e3") != iface.env_key("e4")
    assert iface.head_layout("a5", 7) == [(EE_HEAD, 7)]
    assert iface.head_layout("a2", 12) == [(EE_HEAD, 7), ("fetch", 5)]


def test_unknown_interface_is_one_line(grid) -> None:
    with pytest.raises(BenchError, match="baselines/x.yaml: interface: unknown interface 'nope'"):
        get_interface("nope", grid, "baselines/x.yaml")


def test_quat_to_matrix_matches_known_rotation() -> None:
    q = np.array([[math.cos(0.5), 0, math.sin(0.5), 0]])  # 1 rad about y
    r = quat_to_matrix(q)[0]
    assert np.allclose(r, [[math.cos(1), 0, math.sin(1)], [0, 1, 0], [-math.sin(1), 0, math.cos(1)]], atol=1e-6)


def test_normalisers_pool_by_interface_keys(grid) -> None:
    from dataclasses import dataclass

    @dataclass
    class Ep:
        agent_obs: np.ndarray
        env_obs: np.ndarray
        actions: np.ndarray

    rng = np.random.default_rng(0)
    data = {
        ("a4", "e1"): [Ep(rng.normal(size=(5, 7)), rng.normal(size=(5, 8)), rng.uniform(-1, 1, (5, 7)))],
        ("a1", "e2"): [Ep(rng.normal(size=(5, 7)) + 3, rng.normal(size=(5, 8)), rng.uniform(-1, 1, (5, 12)))],
    }
    n = Normalizers.fit(data, get_interface("shared", grid))
    assert isinstance(n.agent_obs["a4"], ZScore) and n.agent_obs["a4"] is n.agent_obs["a1"]
    assert n.env_obs["e1"] is n.env_obs["e2"]  # the drawers share one
    both = np.concatenate([data[("a4", "e1")][0].actions, data[("a1", "e2")][0].actions[:, :7]])
    assert torch.allclose(n.actions["a4"].low, torch.as_tensor(both.min(0), dtype=torch.float32))
    assert torch.allclose(n.actions["a1"].low[:7], n.actions["a4"].low) and n.actions["a1"].dim == 12
    # round trip through the state dict keeps the kinds
    assert Normalizers.from_state_dict(n.state_dict()) == n


def test_nearly_constant_dimension_is_not_blown_up() -> None:
    m = MinMax(torch.tensor([0.0, 0.5]), torch.tensor([1.0, 0.502]))
    y = m.normalize(torch.tensor([[0.5, 0.6]]))
    assert y[0, 0] == pytest.approx(0.0) and float(y[0, 1]) == pytest.approx(2 * (0.6 - 0.501) / MIN_SCALE)
    x = torch.tensor([[0.3, 0.501]])
    assert torch.allclose(m.denormalize(m.normalize(x)), x, atol=1e-6)
    z = ZScore(torch.tensor([0.0, 1.0]), torch.tensor([2.0, 0.0]))
    assert torch.allclose(z.normalize(torch.tensor([[2.0, 5.0]])), torch.tensor([[1.0, 0.0]]))


@pytest.mark.sim
@pytest.mark.parametrize("agent", ["a1", "a4", "a5"])
@pytest.mark.parametrize("env", ["e1", "e4", "e5"])
def test_every_robot_root_is_unrotated_and_live_features_match(grid, agent: str, env: str) -> None:
    """The shared interface assumes an unrotated root (a Fetch base turns by its yaw joint); the features it reads
    from a live observation are those of the same step as recorded arrays."""
    from modp_bench.grid.make import make_cell_env
    from modp_bench.interface import obs_arrays

    env_ = make_cell_env(grid, agent, env)
    try:
        obs, _ = env_.reset(seed=0)
        q = env_.unwrapped.agent.robot.pose.q.cpu().numpy().reshape(-1)
        assert np.allclose(np.abs(q), [1, 0, 0, 0], atol=1e-6)
        obs, *_ = env_.step(np.zeros(env_.action_space.shape, np.float32))
        iface = get_interface("shared", grid)
        a, e = iface.encode_obs(obs_arrays(obs), agent, env)
        tcp = env_.unwrapped.agent.tcp.pose
        approach = quat_to_matrix(tcp.q.cpu().numpy())[0] @ np.asarray({"a1": (1, 0, 0)}.get(agent, (0, 0, 1)), float)
        yaw = float(obs["agent"]["qpos"][0, 2]) if agent == "a1" else 0.0
        rz = np.array([[math.cos(yaw), math.sin(yaw), 0], [-math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]])
        assert np.allclose(a[0, :3], rz @ approach, atol=1e-5)
        assert 0.0 <= a[0, 6] <= 1.0 + 1e-5 and np.isfinite(e).all()
    finally:
        env_.close()


# -- the same tool pose relative to the same target: the same shared features on every robot, at every base yaw ---
#: What docs/interface.md says each family's TCP frame is: (approach, closing) local axes; Panda and xArm6
#: approach along local z, Fetch's gripper_link along local x; the fingers close along local y.
LOCAL_AXES = {"panda": ((0, 0, 1), (0, 1, 0)), "xarm6": ((0, 0, 1), (0, 1, 0)), "fetch": ((1, 0, 0), (0, 1, 0))}
#: Finger joint values at half opening (Panda 0.04 per finger open, xArm6 knuckle 0 open .. 0.81 closed, Fetch
#: 0.05 per finger open), ``(qpos size, {index: value})``.
HALF_OPEN = {"panda": (9, {7: 0.02, 8: 0.02}), "xarm6": (12, {6: 0.405}), "fetch": (15, {13: 0.025, 14: 0.025})}
FETCH_YAWS = [0.0, 0.3, -1.2, math.pi / 2, 3.0]


def rot_z(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def rot_y(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def matrix_to_quat(r: np.ndarray) -> np.ndarray:
    """A rotation matrix as a (w, x, y, z) quaternion (Shepperd's method; independent of interface.py)."""
    tr = np.trace(r)
    if tr > 0:
        s = 2 * math.sqrt(1 + tr)
        q = [s / 4, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
    else:
        i = int(np.argmax(np.diag(r)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2 * math.sqrt(1 + r[i, i] - r[j, j] - r[k, k])
        q = [0.0] * 4
        q[0] = (r[k, j] - r[j, k]) / s
        q[1 + i], q[1 + j], q[1 + k] = s / 4, (r[j, i] + r[i, j]) / s, (r[k, i] + r[i, k]) / s
    return np.asarray(q)


#: The tool in the robot's base frame: its approach and closing axes, and where it is.
TOOL_FRAME = rot_z(0.4) @ rot_y(2.5)  # columns: approach, closing, approach x closing
APPROACH, CLOSING = TOOL_FRAME[:, 0], TOOL_FRAME[:, 1]
TCP = np.array([0.1, 0.05, 0.3])
#: Base-frame vectors the env features are: tool -> object, object -> goal (bin), tool -> handle, drawer axis.
TO_OBJ, OBJ_TO_GOAL = np.array([0.12, -0.03, -0.25]), np.array([0.2, 0.1, 0.0])
TO_HANDLE, DRAWER_AXIS = np.array([0.3, -0.1, 0.05]), np.array([-0.8, 0.6, 0.0])


def tool_pose_obs(grid, agent: str, env: str, yaw: float = 0.0, base=(0.0, 0.0), rng=None) -> dict:
    """Synthetic state_dict arrays (one step) of ``agent`` in ``env`` with the tool at TOOL_FRAME / TCP in the
    base frame, the base at ``base`` (world x, y) turned by ``yaw`` (Fetch only; fixed arms stand unrotated),
    half open, the other joints at random values and the targets at the base-frame offsets above."""
    family = grid.agents[agent].family
    world = rot_z(yaw)

    def point(p_base: np.ndarray) -> np.ndarray:  # a base-frame point in the world
        return np.array([base[0], base[1], 0.0]) + world @ p_base

    axes = np.stack([np.asarray(a, float) for a in LOCAL_AXES[family]], 1)
    local = np.concatenate([axes, np.cross(axes[:, 0], axes[:, 1])[:, None]], 1)  # the TCP frame's local tool axes
    tcp_rot = world @ TOOL_FRAME @ local.T  # world rotation of the TCP link: its local axes onto the tool's
    n, fingers = HALF_OPEN[family]
    rng = rng or np.random.default_rng(0)
    qpos = rng.uniform(-1, 1, n)
    for i, v in fingers.items():
        qpos[i] = v
    if family == "fetch":
        qpos[:3] = [base[0], base[1], yaw]
    obj = point(TCP + TO_OBJ)
    extra = {
        "tcp_pose": np.concatenate([point(TCP), matrix_to_quat(tcp_rot)]),
        "obj_pose": np.concatenate([obj, matrix_to_quat(rot_z(1.0))]),
        "goal_pos": obj + world @ OBJ_TO_GOAL,
        "bin_pos": obj + world @ OBJ_TO_GOAL,
        "tcp_to_obj_pos": world @ TO_OBJ,
        "is_grasped": np.array([1.0]),
        "tcp_to_handle_pos": world @ TO_HANDLE,
        "drawer_axis": world @ DRAWER_AXIS,
        "drawer_qpos": np.array([0.07]),
        "open_frac": np.array([0.35]),
    }
    arrays = {"agent": {"qpos": qpos, "qvel": rng.uniform(-1, 1, n)}, "extra": extra}
    return {part: {k: np.asarray(v, np.float32).reshape(1, -1) for k, v in d.items()} for part, d in arrays.items()}


#: The shared features of that tool pose, written out from the definitions in docs/interface.md.
EXPECTED_ENV = {
    "e1": np.concatenate([TO_HANDLE, DRAWER_AXIS, [0.07, 0.35]]),  # drawer: tool->handle, axis, qpos, fraction
    "e4": np.concatenate([TO_OBJ, OBJ_TO_GOAL]),  # PushCube: tool->cube, cube->goal
    "e5": np.concatenate([TO_OBJ, OBJ_TO_GOAL, [1.0]]),  # PlaceSphere: tool->sphere, sphere->bin, grasped
}
EXPECTED_AGENT = np.concatenate([APPROACH, CLOSING, [0.5]])


def robot_poses(grid) -> list[tuple[str, float, tuple[float, float]]]:
    """Every agent of the grid at its base; every Fetch variant also at the other yaws and elsewhere on the floor."""
    out = []
    for agent, spec in grid.agents.items():
        if spec.family == "fetch":
            out += [(agent, yaw, (-1.05 + 0.2 * i, 0.3 * i)) for i, yaw in enumerate(FETCH_YAWS)]
        else:
            out.append((agent, 0.0, (-0.615, 0.0)))
    return out


@pytest.mark.parametrize("env", ["e1", "e2", "e3", "e4", "e5"])
def test_same_tool_pose_gives_the_same_shared_features_on_every_robot(grid, env: str) -> None:
    """Panda, xArm6 and the three Fetch variants (each at five base yaws and positions, random arm joints): the
    same tool pose relative to the same targets is the same agent part and the same env part."""
    iface = get_interface("shared", grid)
    families = {grid.agents[a].family for a, _, _ in robot_poses(grid)}
    assert families == {"panda", "xarm6", "fetch"}
    expected_env = EXPECTED_ENV["e1" if grid.envs[env].env_id == "ModpDrawer-v1" else env]
    for i, (agent, yaw, base) in enumerate(robot_poses(grid)):
        obs = tool_pose_obs(grid, agent, env, yaw, base, np.random.default_rng(i))
        a, e = iface.encode_obs(obs, agent, env)
        where = f"{agent} ({grid.agents[agent].family}) yaw {yaw:.2f}"
        assert np.allclose(a[0], EXPECTED_AGENT, atol=1e-5), where
        assert np.allclose(e[0], expected_env, atol=1e-5), where


def test_shared_features_ignore_joints_and_follow_the_tool(grid) -> None:
    """Other joint values (the null space of the same tool pose) change nothing; another tool pose does."""
    iface = get_interface("shared", grid)
    ref = iface.encode_obs(tool_pose_obs(grid, "a2", "e4", 0.3, rng=np.random.default_rng(1)), "a2", "e4")
    other = iface.encode_obs(tool_pose_obs(grid, "a2", "e4", 0.3, rng=np.random.default_rng(2)), "a2", "e4")
    assert np.array_equal(ref[0], other[0]) and np.array_equal(ref[1], other[1])
    turned = tool_pose_obs(grid, "a2", "e4", 0.3)
    turned["extra"]["tcp_pose"][0, 3:] = matrix_to_quat(rot_z(0.3) @ rot_z(0.5) @ TOOL_FRAME)  # another tool pose
    a, _ = iface.encode_obs(turned, "a2", "e4")
    assert not np.allclose(a[0, :6], ref[0][0, :6], atol=1e-3)
    # a base yawed without the tool moving in the world: the tool turns the other way in the base frame
    moved = tool_pose_obs(grid, "a2", "e4", 0.3)
    moved["agent"]["qpos"][0, 2] = 0.8
    a, e = iface.encode_obs(moved, "a2", "e4")
    assert np.allclose(a[0, :3], rot_z(-0.5) @ APPROACH, atol=1e-5)
    assert np.allclose(e[0, :3], rot_z(-0.5) @ TO_OBJ, atol=1e-5)


@pytest.mark.sim
def test_live_tool_axes_mean_the_same_on_every_family_and_turn_with_the_base(grid) -> None:
    """In the simulator: on Fetch, xArm6 and Panda the closing axis lies along the line between the two fingers
    and the approach axis is perpendicular to it, pointing down at the reset pose (docs/interface.md's reading
    of each family's TCP frame); turning Fetch's base (its yaw joint) with the arm joints fixed leaves the
    base-frame tool features as they were."""
    from modp_bench.grid.make import make_cell_env
    from modp_bench.interface import obs_arrays

    iface = get_interface("shared", grid)
    for agent in ("a1", "a4", "a5"):
        env = make_cell_env(grid, agent, "e4")
        try:
            obs, _ = env.reset(seed=0)
            u = env.unwrapped
            a, _ = iface.encode_obs(obs_arrays(obs), agent, "e4")
            approach, closing = a[0, :3], a[0, 3:6]
            f1, f2 = (link.pose.p.cpu().numpy().reshape(-1) for link in (u.agent.finger1_link, u.agent.finger2_link))
            fingers = (f2 - f1) / np.linalg.norm(f2 - f1)  # world = base frame at yaw 0 and for the fixed arms
            assert abs(float(closing @ fingers)) > 0.99, (agent, closing, fingers)
            assert abs(float(approach @ closing)) < 1e-5 and approach[2] < -0.8, (agent, approach)
            if grid.agents[agent].family == "fetch":
                for yaw in (0.7, -2.0, 3.0):
                    q = u.agent.robot.get_qpos().clone()
                    q[0, 2] = yaw
                    u.agent.robot.set_qpos(q)  # moves every link at once (no physics step)
                    turned = u.get_obs()
                    assert float(turned["agent"]["qpos"][0, 2]) == pytest.approx(yaw, abs=1e-6)
                    b, _ = iface.encode_obs(obs_arrays(turned), agent, "e4")
                    assert np.allclose(b, a, atol=1e-5), (yaw, b, a)
        finally:
            env.close()
