"""The ``proprio`` interface (modp_bench/interface.py, docs/interface.md): HPT's layout, a proprioception stem per
embodiment over the shared tool features plus range-relative joint positions. It tells the three Fetch variants
apart in the same tool pose, reads env features exactly as ``shared`` does, and (sim) matches the live robots'
joints and limits and runs mlp, hpt and modp end to end."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from helpers import MODP_TINY, TINY_TRAIN, Ep, collect_tiny, run_args, run_cli

from modp_bench.data.normalize import Normalizers, ZScore
from modp_bench.interface import EE_HEAD, PROPRIO_JOINTS, QPOS_JOINTS, TOOL_DIM, get_interface

#: Agent-part sizes: 7 tool features + one number per bounded joint + sin, cos per unbounded one.
DIMS = {"a1": 20, "a2": 20, "a3": 20, "a4": 13, "a5": 14}
FAMILY_OF = {"a1": "fetch", "a2": "fetch", "a3": "fetch", "a4": "xarm6", "a5": "panda"}
PROPRIO = ["--set", "interface=proprio"]


def fetch_qpos(t: int = 3) -> np.ndarray:
    """A Fetch joint state inside every variant's ranges (the intersection of a1..a3's), base yawed 0.3 rad."""
    q = dict.fromkeys(QPOS_JOINTS["fetch"], 0.0)
    q |= {"root_x_axis_joint": 0.4, "root_z_rotation_joint": 0.3, "torso_lift_joint": 0.2, "shoulder_pan_joint": 0.5}
    q |= {"shoulder_lift_joint": -0.5, "upperarm_roll_joint": 2.0, "elbow_flex_joint": 1.2, "wrist_flex_joint": 0.9}
    q |= {"wrist_roll_joint": -3.5, "r_gripper_finger_joint": 0.03, "l_gripper_finger_joint": 0.03}
    return np.tile(np.array([q[j] for j in QPOS_JOINTS["fetch"]], np.float32), (t, 1))


def obs_of(family: str, env_id: str, t: int = 3) -> dict:
    """Nested state_dict arrays of one situation: the same TCP pose and task objects on any robot."""
    rng = np.random.default_rng(0)
    n = len(QPOS_JOINTS[family])
    qpos = fetch_qpos(t) if family == "fetch" else np.tile(rng.uniform(-0.5, 0.5, n).astype(np.float32), (t, 1))
    quat = np.tile(np.array([math.cos(0.4), 0.3, 0.0, math.sin(0.4)], np.float32), (t, 1))
    tcp = np.concatenate([np.tile([[0.1, -0.05, 0.3]], (t, 1)), quat], 1).astype(np.float32)
    obj = np.concatenate([np.tile([[0.2, 0.1, 0.02]], (t, 1)), np.tile([1, 0, 0, 0], (t, 1))], 1).astype(np.float32)
    extra = {
        "ModpPushCube-v1": {"tcp_pose": tcp, "obj_pose": obj, "goal_pos": np.tile([[0.4, 0.0, 0.0]], (t, 1))},
        "ModpPlaceSphere-v1": {
            "tcp_pose": tcp,
            "obj_pose": obj,
            "tcp_to_obj_pos": obj[:, :3] - tcp[:, :3],
            "bin_pos": np.tile([[0.3, -0.2, 0.0]], (t, 1)),
            "is_grasped": np.zeros((t, 1)),
        },
        "ModpDrawer-v1": {
            "tcp_pose": tcp,
            "tcp_to_handle_pos": np.tile([[0.3, 0.05, 0.1]], (t, 1)),
            "drawer_axis": np.tile([[-0.9, 0.42, 0.0]], (t, 1)),
            "drawer_qpos": np.full((t, 1), 0.1),
            "open_frac": np.full((t, 1), 0.4),
        },
    }[env_id]
    return {"agent": {"qpos": qpos, "qvel": np.zeros_like(qpos)}, "extra": {k: np.asarray(v) for k, v in extra.items()}}


def test_fetch_variants_get_different_inputs_in_the_same_tool_pose(grid) -> None:
    """The bar: the same joint state (so the same tool pose) is a different agent input on a1, a2 and a3, because
    each joint is read against the variant's own range; under ``shared`` the three are identical."""
    proprio, shared = get_interface("proprio", grid), get_interface("shared", grid)
    obs = obs_of("fetch", "ModpDrawer-v1")
    got = {a: proprio.encode_obs(obs, a, "e1")[0] for a in ("a1", "a2", "a3")}
    same = {a: shared.encode_obs(obs, a, "e1")[0] for a in ("a1", "a2", "a3")}
    assert all(np.array_equal(same["a1"], same[a]) for a in ("a2", "a3"))
    for a in ("a1", "a2", "a3"):
        assert got[a].shape == (3, DIMS[a])
        assert np.array_equal(got[a][:, :TOOL_DIM], same[a])  # the tool features come first, unchanged
    for x, y in [("a1", "a2"), ("a1", "a3"), ("a2", "a3")]:
        assert np.abs(got[x][:, TOOL_DIM:] - got[y][:, TOOL_DIM:]).max() > 0.05, (x, y)
    # wrist_flex at 0.9 rad: a3's high limit (+1), near a2's (0.95), mid-range on a1 (stock +-2.16)
    col = TOOL_DIM + 10  # torso, head pan, shoulder pan, head tilt, shoulder lift, upperarm roll (sin, cos), elbow,
    # forearm roll (sin, cos), then wrist flex
    assert got["a3"][0, col] == pytest.approx(1.0, abs=1e-5)
    assert got["a2"][0, col] == pytest.approx(2 * (0.9 + 1.05) / 2.0 - 1, abs=1e-5)
    assert got["a1"][0, col] == pytest.approx(0.9 / 2.16, abs=1e-5)
    # unbounded roll joints enter as sin, cos; the same on every variant
    roll = TOOL_DIM + 5
    assert np.allclose(got["a1"][0, roll : roll + 2], [math.sin(2.0), math.cos(2.0)], atol=1e-6)
    assert np.allclose(got["a2"][0, -2:], [math.sin(-3.5), math.cos(-3.5)], atol=1e-6)
    assert np.abs(np.concatenate(list(got.values()))[:, TOOL_DIM:]).max() <= 1.0 + 1e-6


@pytest.mark.parametrize("agent", ["a1", "a4", "a5"])
@pytest.mark.parametrize("env", ["e1", "e3", "e4", "e5"])
def test_env_part_heads_and_actions_are_shared_s(grid, agent: str, env: str) -> None:
    proprio, shared = get_interface("proprio", grid), get_interface("shared", grid)
    obs = obs_of(FAMILY_OF[agent], grid.envs[env].env_id)
    (a_p, e_p), (a_s, e_s) = proprio.encode_obs(obs, agent, env), shared.encode_obs(obs, agent, env)
    assert np.array_equal(e_p, e_s) and np.array_equal(a_p[:, :TOOL_DIM], a_s)
    assert (
        a_p.shape[1]
        == DIMS[agent]
        == TOOL_DIM + sum(1 if math.isfinite(hi - lo) else 2 for _, lo, hi in proprio.joint_ranges(agent))
    )
    assert proprio.env_key(env) == shared.env_key(env) and proprio.obs_normalizer == shared.obs_normalizer
    n = 12 if FAMILY_OF[agent] == "fetch" else 7
    assert (
        proprio.head_layout(agent, n) == shared.head_layout(agent, n) and proprio.head_layout(agent, n)[0][0] == EE_HEAD
    )
    raw = np.random.default_rng(1).uniform(-1, 1, (4, n)).astype(np.float32)
    assert np.array_equal(proprio.encode_actions(raw, agent), shared.encode_actions(raw, agent))
    assert np.allclose(proprio.decode_actions(proprio.encode_actions(raw, agent), agent), raw, atol=1e-6)


def test_stems_and_agent_normalisers_are_keyed_by_embodiment(grid) -> None:
    iface = get_interface("proprio", grid)
    agents, envs = sorted(grid.agents), sorted(grid.envs)
    dims = {a: 12 if FAMILY_OF[a] == "fetch" else 7 for a in agents}
    sharing = iface.sharing(agents, envs, dims)
    assert sharing["agent"] == {a: a for a in agents}  # one proprioception stem per embodiment, Fetch variants too
    assert sharing["env"] == get_interface("shared", grid).sharing(agents, envs, dims)["env"]
    assert sharing["heads"]["a2"] == [[EE_HEAD, 7], ["fetch", 5]] and sharing["heads"]["a5"] == [[EE_HEAD, 7]]
    rng = np.random.default_rng(0)
    data = {
        (a, e): [Ep(rng.normal(size=(5, DIMS[a])), rng.normal(size=(5, 8)), rng.uniform(-1, 1, (5, dims[a])))]
        for a, e in [("a1", "e1"), ("a2", "e2"), ("a4", "e1")]
    }
    n = Normalizers.fit(data, iface)
    assert isinstance(n.agent_obs["a1"], ZScore) and n.agent_obs["a1"] is not n.agent_obs["a2"]
    assert torch.allclose(n.agent_obs["a1"].mean, torch.as_tensor(data[("a1", "e1")][0].agent_obs.mean(0)).float())
    assert n.env_obs["e1"] is n.env_obs["e2"]  # the drawers share one, as under shared


def test_every_family_reads_its_arm_and_body_joints() -> None:
    assert PROPRIO_JOINTS["fetch"] == tuple(
        f"{j}_joint"
        for j in "torso_lift head_pan shoulder_pan head_tilt shoulder_lift upperarm_roll elbow_flex forearm_roll "
        "wrist_flex wrist_roll".split()
    )
    assert PROPRIO_JOINTS["panda"] == tuple(f"panda_joint{i}" for i in range(1, 8))
    assert PROPRIO_JOINTS["xarm6"] == tuple(f"joint{i}" for i in range(1, 7))


@pytest.mark.sim
def test_joint_order_and_limits_are_the_live_robots(grid) -> None:
    """``QPOS_JOINTS`` is each robot's qpos order and ``joint_ranges`` its live limits (the narrowed ones on a2,
    a3); a live observation encodes to finite features of the documented size."""
    from modp_bench.grid.make import make_cell_env
    from modp_bench.interface import obs_arrays

    iface = get_interface("proprio", grid)
    for agent in grid.agents:
        env = make_cell_env(grid, agent, "e4")
        try:
            obs, _ = env.reset(seed=0)
            robot = env.unwrapped.agent.robot
            assert tuple(j.name for j in robot.get_active_joints()) == QPOS_JOINTS[FAMILY_OF[agent]], agent
            live = robot.get_qlimits()[0].cpu().numpy()
            for i, low, high in iface.joint_ranges(agent):
                assert np.allclose(live[i], [low, high], atol=1e-5), (agent, QPOS_JOINTS[FAMILY_OF[agent]][i])
            a, e = iface.encode_obs(obs_arrays(obs), agent, "e4")
            assert a.shape == (1, DIMS[agent]) and np.isfinite(a).all() and np.isfinite(e).all()
        finally:
            env.close()


@pytest.mark.sim
def test_mlp_hpt_and_modp_run_end_to_end_under_proprio(tiny) -> None:
    collect_tiny(tiny, "a4:e4,a4:e5,a5:e4")
    for method in ("mlp", "hpt", "modp"):
        extra = MODP_TINY if method == "modp" else []
        r = run_cli(*run_args(tiny, method), *TINY_TRAIN, *extra, "--set", "eval.parallel_envs=2", *PROPRIO)
        assert r.returncode == 0, (method, r.stderr[-3000:])
        run = tiny["out"] / "canonical" / "cross-domain" / method / "seed0"
        m = json.loads((run / "metrics.json").read_text())
        assert m["interface"] == "proprio" and m["cells"]["a5:e5"]["episodes"] == 2, method
