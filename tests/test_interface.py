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
