"""Scripted experts: action layout read from the controllers, one successful episode per representative cell,
a negative control (no grasp, no success), the registry's errors and ``modp-bench experts``' tables."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from modp_bench.errors import BenchError
from modp_bench.grid.config import cell_key, load_grid
from modp_bench.seeds import EVAL_SEED_START

GRID = load_grid()

#: At least one cell per env (e1..e5) and per robot family (Fetch variants, xArm6, Panda).
REPRESENTATIVE = [("a1", "e1"), ("a3", "e2"), ("a2", "e3"), ("a5", "e4"), ("a4", "e5"), ("a4", "e2"), ("a3", "e4")]


@pytest.fixture(scope="module")
def sim():
    from modp_bench.experts.core import quiet_maniskill
    from modp_bench.grid import make

    quiet_maniskill()
    return make


@pytest.mark.sim
def test_robot_io_reads_layout_and_gripper_from_the_controllers(sim):
    from modp_bench.experts.base import RobotIO

    fetch = sim.make_cell_env(GRID, "a1", "e4")
    xarm = sim.make_cell_env(GRID, "a4", "e4")
    try:
        fetch.reset(seed=0)
        xarm.reset(seed=0)
        io = RobotIO(fetch)
        assert io.dim == 12 and io.has_base
        assert (io.slices["arm"], io.slices["gripper"], io.slices["body"], io.slices["base"]) == (
            slice(0, 6),
            slice(6, 7),
            slice(7, 10),
            slice(10, 12),
        )
        assert (io.gripper.open, io.gripper.closed) == (1.0, -1.0)  # normalised controller
        assert io.rot_scale < 0  # ManiSkill multiplies the rotation action by the negative bound
        # Fetch's TCP is its palm: the finger tips sit ~3 cm below it at the table pose
        assert -0.04 < io.tip_offset()[2] < -0.02
        io = RobotIO(xarm)
        assert io.dim == 7 and not io.has_base and io.gripper_key == "gripper_active"
        assert io.gripper.open == pytest.approx(0.0) and io.gripper.closed == pytest.approx(0.81)  # absolute
        a = io.action(io.arm_action(io.tcp_pose()[0] + np.array([0.05, 0, 0])), io.gripper.closed)
        assert a.shape == (7,) and a[0] == pytest.approx(1.0) and a[6] == pytest.approx(0.81)
        assert np.all(np.abs(a[:6]) <= 1.0)
    finally:
        fetch.close()
        xarm.close()


@pytest.mark.sim
@pytest.mark.parametrize(("agent", "env"), REPRESENTATIVE, ids=[cell_key(a, e) for a, e in REPRESENTATIVE])
def test_expert_episode_succeeds(sim, agent, env):
    from modp_bench.experts import expert_for, run_episode

    e = sim.make_cell_env(GRID, agent, env)
    try:
        res = run_episode(e, expert_for(GRID, agent, env), EVAL_SEED_START)
    finally:
        e.close()
    assert res.success, f"expert failed on {cell_key(agent, env)} seed {EVAL_SEED_START}"
    assert res.steps < GRID.envs[env].max_episode_steps
    assert len(res.actions) == res.steps and res.actions[0].shape == (12 if agent in ("a1", "a2", "a3") else 7,)


@pytest.mark.sim
def test_drawer_does_not_open_without_a_grasp(sim):
    """Negative control: the same expert with its gripper never closing moves the handle but fails."""
    from modp_bench.experts import expert_for
    from modp_bench.experts.base import GripperValues

    e = sim.make_cell_env(GRID, "a5", "e1")
    try:
        expert = expert_for(GRID, "a5", "e1")
        obs, _ = e.reset(seed=EVAL_SEED_START)
        expert.reset(e, EVAL_SEED_START)
        g = expert.io.gripper
        expert.io.gripper = GripperValues(open=g.open, closed=g.open)
        success, phases = False, set()
        for _ in range(GRID.envs["e1"].max_episode_steps):
            obs, _, _, truncated, info = e.step(expert.act(e, obs))
            phases.add(expert.phase)
            success = success or bool(info["success"][0])
        assert "pull" in phases and not success
        assert float(e.unwrapped.open_fraction()[0]) < 0.2
    finally:
        e.close()


def test_expert_for_unknown_env_names_the_grid_field(write_grid):
    from modp_bench.experts import expert_for

    def edit(raw):
        raw["envs"]["e4"]["env_id"] = "PickCube-v1"

    grid = load_grid(write_grid(edit))
    with pytest.raises(BenchError) as err:
        expert_for(grid, "a5", "e4")
    assert err.value.field == "envs.e4.env_id" and err.value.file == grid.source


def test_every_grid_env_has_an_expert():
    from modp_bench.experts import ENV_FAMILIES, expert_for

    for a, e in GRID.cells:
        assert GRID.envs[e].env_id in ENV_FAMILIES
        assert expert_for(GRID, a, e).family == ENV_FAMILIES[GRID.envs[e].env_id]


@pytest.mark.sim
def test_experts_command_writes_tables_with_provenance(sim, tmp_path):
    from modp_bench.experts.report import experts_cmd

    stats = experts_cmd(cells="a5:e4", episodes=2, out=tmp_path)
    assert [s.cell for s in stats] == ["a5:e4"] and stats[0].episodes == 2
    rows = list(csv.DictReader((tmp_path / "experts.csv").open()))
    assert rows[0]["cell"] == "a5:e4" and int(rows[0]["successes"]) == stats[0].successes
    assert float(rows[0]["success_rate"]) == pytest.approx(stats[0].success_rate, abs=1e-3)
    md = (tmp_path / "experts.md").read_text()
    assert "| a5:e4 | panda | ModpPushCube-v1 |" in md and "Generated by" in md and "mani-skill 3.0.1" in md
    assert f"{EVAL_SEED_START}..{EVAL_SEED_START + 1}" in md
    assert not (tmp_path / "experts.partial.json").exists()


def test_experts_command_rejects_bad_options(tmp_path):
    from modp_bench.experts.report import experts_cmd

    with pytest.raises(BenchError) as err:
        experts_cmd(cells="a9:e4", episodes=2, out=tmp_path)
    assert err.value.field == "--cells"
    with pytest.raises(BenchError) as err:
        experts_cmd(cells="a5:e4", episodes=0, out=tmp_path)
    assert err.value.field == "--episodes"
    assert not (tmp_path / "experts.md").exists()


@pytest.mark.sim
def test_experts_command_resumes_from_its_partial_file(sim, tmp_path, monkeypatch):
    """A killed run leaves experts.partial.json; a rerun (same grid, episodes, commit) reuses its cells."""
    import json
    from dataclasses import asdict

    from modp_bench import provenance
    from modp_bench.experts.report import PARTIAL, experts_cmd, run_cell

    monkeypatch.setattr(provenance, "git_commit", lambda: "0" * 40)  # others may commit meanwhile
    done = run_cell(None, "a4", "e4", 1)
    done.wall_per_episode_s = 123.0  # a marker no real run produces
    key = {"grid_hash": GRID.hash(), "episodes": 1, "commit": "0" * 40}
    (tmp_path / PARTIAL).write_text(json.dumps({"key": key, "cells": [asdict(done)]}))
    stats = experts_cmd(cells="a4:e4,a5:e4", episodes=1, out=tmp_path)
    assert [s.cell for s in stats] == ["a4:e4", "a5:e4"]
    assert stats[0].wall_per_episode_s == 123.0 and stats[1].wall_per_episode_s < 123.0
    assert "| a4:e4 | xarm6_robotiq |" in (tmp_path / "experts.md").read_text()
    assert not (tmp_path / PARTIAL).exists()


@pytest.mark.sim
@pytest.mark.parametrize("env_id", ["e1", "e4"])
def test_a2_limits_bind_during_expert_episodes(sim, env_id: str) -> None:
    """a2's narrowed joints reach their bounds in a drawer and a tabletop episode (docs/grid.md: an 85% symmetric
    narrowing never did, which made a2's demos bitwise a1's), and a1's expert then moves differently."""
    from modp_bench.experts import expert_for

    limits = GRID.agents["a2"].joint_limits
    qpos = {}
    for agent in ("a1", "a2"):
        env = sim.make_cell_env(GRID, agent, env_id)
        try:
            expert = expert_for(GRID, agent, env_id)
            obs, _ = env.reset(seed=EVAL_SEED_START)
            expert.reset(env, EVAL_SEED_START)
            robot = env.unwrapped.agent.robot
            names = [j.name for j in robot.get_active_joints()]
            trace = []
            for _ in range(30):
                obs, *_ = env.step(expert.act(env, obs))
                trace.append(robot.get_qpos()[0].cpu().numpy().copy())
            qpos[agent] = (names, np.stack(trace))
        finally:
            env.close()
    names, q2 = qpos["a2"]
    touched = [
        j for j, (lo, hi) in limits.items() if np.any(np.isclose(q2[:, names.index(j)], [[lo], [hi]], atol=0.02))
    ]
    assert touched, f"no narrowed joint of a2 reached its bound in {env_id}"
    assert not np.allclose(qpos["a1"][1], q2, atol=1e-3)


@pytest.mark.sim
@pytest.mark.parametrize(("agent", "env"), [("a5", "e5"), ("a4", "e1")], ids=["a5:e5", "a4:e1"])
def test_expert_closing_ends_when_the_observation_says_so(sim, agent, env):
    """Phase changes follow the observation (docs/experts.md): PlaceSphere never holds the closed gripper on a
    sphere the observation reports grasped; a drawer expert holds at most one step at the final opening."""
    from modp_bench.experts import expert_for
    from modp_bench.interface import get_interface, obs_arrays

    interface = get_interface("shared", GRID)
    e = sim.make_cell_env(GRID, agent, env)
    try:
        expert = expert_for(GRID, agent, env)
        obs, _ = e.reset(seed=EVAL_SEED_START)
        expert.reset(e, EVAL_SEED_START)
        closing = []  # (agent features, env features) of the observations that got a closing-phase action
        for _ in range(GRID.envs[env].max_episode_steps):
            action = expert.act(e, obs)
            if expert.phase == "close":
                closing.append(interface.encode_obs(obs_arrays(obs), agent, env))
            obs, _, _, _, info = e.step(action)
            if bool(info["success"][0]):
                break
        assert bool(info["success"][0]) and closing
        if env == "e5":
            assert all(float(env_f[0, -1]) < 0.5 for _, env_f in closing)  # is_grasped is the last env feature
        else:
            openings = [float(agent_f[0, -1]) for agent_f, _ in closing]  # the opening is the last agent feature
            at_rest = [i for i in range(1, len(openings)) if abs(openings[i] - openings[i - 1]) < 0.01]
            assert len(at_rest) <= 1, openings
    finally:
        e.close()
