"""Grid YAML loading, agent registration and the `modp-bench grid` CLI without the simulator."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from modp_bench.errors import BenchError
from modp_bench.grid.config import load_grid


def _one_line(exc: BenchError, path, field: str | None) -> None:
    text = str(exc)
    assert "\n" not in text
    assert text.startswith(str(path))
    if field is not None:
        assert exc.field == field and f": {field}: " in text


def test_malformed_yaml_names_file_and_line(tmp_path):
    path = tmp_path / "grid.yaml"
    path.write_text("agents:\n  a1: {robot_uid: fetch_a1\n envs: [\n")
    with pytest.raises(BenchError) as info:
        load_grid(path)
    _one_line(info.value, path, None)
    assert "malformed YAML" in str(info.value) and "line" in str(info.value)


@pytest.mark.parametrize(
    ("edit", "field"),
    [
        (lambda g: g["agents"]["a1"].pop("robot_uid"), "agents.a1.robot_uid"),
        (lambda g: g["envs"]["e4"].pop("env_id"), "envs.e4.env_id"),
        (lambda g: g["envs"]["e2"].update(max_episode_steps=0), "envs.e2.max_episode_steps"),
        (lambda g: g.pop("control_mode"), "grid.control_mode"),
        (
            lambda g: g["agents"]["a2"]["joint_limits"].update(shoulder_pan_joint=[1.0, -1.0]),
            "agents.a2.joint_limits.shoulder_pan_joint",
        ),
        (
            lambda g: g["agents"]["a3"]["joint_limits"].update(elbow_flex_joint=[0.5]),
            "agents.a3.joint_limits.elbow_flex_joint",
        ),
    ],
)
def test_loader_errors_name_the_field(write_grid, edit, field):
    path = write_grid(edit)
    with pytest.raises(BenchError) as info:
        load_grid(path)
    _one_line(info.value, path, field)


@pytest.mark.parametrize(
    ("edit", "field", "words"),
    [
        (
            lambda g: g["agents"]["a2"]["joint_limits"].update(not_a_joint=[-0.1, 0.1]),
            "agents.a2.joint_limits.not_a_joint",
            "no movable joint",
        ),
        (
            lambda g: g["agents"]["a3"]["joint_limits"].update(shoulder_pan_joint=[-2.0, 2.0]),
            "agents.a3.joint_limits.shoulder_pan_joint",
            "outside the URDF range",
        ),
        (
            lambda g: g["agents"]["a5"].update(joint_limits={"panda_joint1": [-1, 1]}),
            "agents.a5.joint_limits",
            "need a base_uid",
        ),
        (lambda g: g["agents"]["a4"].update(robot_uid="no_such_robot"), "agents.a4.robot_uid", "not a registered"),
        (lambda g: g["agents"]["a1"].update(robot_uid="fetch"), "agents.a1.robot_uid", "its own robot_uid"),
        (lambda g: g["agents"]["a2"].update(base_uid="nobody"), "agents.a2.base_uid", "not a registered"),
    ],
)
def test_bad_agents_rejected_at_registration(write_grid, edit, field, words):
    from modp_bench.grid.agents import register_grid_agents

    path = write_grid(edit)
    with pytest.raises(BenchError) as info:
        register_grid_agents(load_grid(path))
    _one_line(info.value, path, field)
    assert words in str(info.value)


def test_variants_registered_with_yaml_limits(grid):
    from mani_skill.agents.registration import REGISTERED_AGENTS
    from mani_skill.agents.robots.fetch import Fetch
    from mani_skill.utils.registration import REGISTERED_ENVS

    import modp_bench.grid.make  # noqa: F401  (registers agents and envs)
    from modp_bench.grid.agents import SUPPORTED_ROBOTS

    for spec in grid.agents.values():
        cls = REGISTERED_AGENTS[spec.robot_uid].agent_cls
        if spec.base_uid == "fetch":
            assert issubclass(cls, Fetch) and cls is not Fetch
            assert cls.uid == spec.robot_uid
            assert cls.joint_limits == spec.joint_limits
        assert spec.robot_uid in SUPPORTED_ROBOTS
    for env in grid.envs.values():
        assert env.env_id in REGISTERED_ENVS


def test_variants_differ_materially(grid):
    """The Fetch variants differ: >= 3 joints narrowed >= 20 % between the widest and the narrowest variant."""
    from modp_bench.grid.agents import stock_joint_limits

    fetch = [a for a in grid.agents.values() if a.base_uid == "fetch"]
    stock = stock_joint_limits("fetch")

    def width(agent, joint):
        lo, hi = agent.joint_limits.get(joint, stock[joint])
        return hi - lo

    joints = sorted({j for a in fetch for j in a.joint_limits if math.isfinite(stock[j][1] - stock[j][0])})
    total = {a.id: sum(width(a, j) for j in joints) for a in fetch}
    widest = max(fetch, key=lambda a: total[a.id])
    narrowed = {a.id: [j for j in joints if width(a, j) <= 0.8 * width(widest, j)] for a in fetch}
    assert max(len(v) for v in narrowed.values()) >= 3, narrowed  # a3: 4 joints at 75 %
    # and no two variants share their ranges (a2 is narrowed one-sided, a3 symmetrically: docs/grid.md)
    bounds = {a.id: tuple(a.joint_limits.get(j, stock[j]) for j in joints) for a in fetch}
    assert len(set(bounds.values())) == len(fetch), bounds


def test_split_obs_contract():
    from modp_bench.grid.make import obs_layout, split_obs

    obs = {
        "agent": {"qpos": torch.arange(3.0)[None], "qvel": torch.arange(3.0, 6.0)[None]},
        "extra": {
            "is_grasped": torch.tensor([True]),
            "tcp_pose": torch.arange(10.0, 17.0)[None],
            "goal_pos": torch.arange(20.0, 23.0)[None],
        },
    }
    a, e = split_obs(obs)
    assert a.dtype == np.float32 and e.dtype == np.float32 and a.ndim == e.ndim == 1
    np.testing.assert_array_equal(a, np.r_[np.arange(6.0), np.arange(10.0, 17.0)])
    np.testing.assert_array_equal(e, np.r_[1.0, np.arange(20.0, 23.0)])
    assert obs_layout(obs) == {
        "agent": [("qpos", 3), ("qvel", 3), ("tcp_pose", 7)],
        "env": [("is_grasped", 1), ("goal_pos", 3)],
    }


@pytest.mark.parametrize(
    ("kwargs", "words"),
    [({"style": "Z"}, "unknown drawer style"), ({"no_such_kwarg": 1}, "no_such_kwarg")],
)
def test_bad_env_kwargs_are_bench_errors(write_grid, kwargs, words):
    from modp_bench.grid.make import make_cell_env

    path = write_grid(lambda g: g["envs"]["e1"]["kwargs"].update(kwargs))
    with pytest.raises(BenchError) as info:
        make_cell_env(load_grid(path), "a5", "e1")
    _one_line(info.value, path, "envs.e1.kwargs")
    assert words in str(info.value)


def test_show_grid_json_without_simulator(grid, capsys):
    from modp_bench.grid.show import show_grid

    assert show_grid(None, as_json=True, dims=False) == 0
    payload = json.loads(capsys.readouterr().out)
    assert payload["control_mode"] == "pd_ee_delta_pose" and payload["hash"] == grid.hash()
    assert [a["id"] for a in payload["agents"]] == list(grid.agents)
    assert [e["id"] for e in payload["envs"]] == list(grid.envs)
    assert len(payload["cells"]) == 25 and "agent_obs" not in payload["cells"]["a1:e1"]
    a3 = next(a for a in payload["agents"] if a["id"] == "a3")
    assert a3["range_kept"]["shoulder_pan_joint"] == pytest.approx(0.75, abs=0.01)


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--cells", "a9:e1"], "unknown agent"),
        (["--cells", "a1-e1"], "AGENT:ENV"),
        (["--steps", "-1"], "--steps"),
    ],
)
def test_grid_cli_bad_input_exits_2(args, words):
    from modp_bench.cli import app

    res = CliRunner().invoke(app, ["grid", *args])
    assert res.exit_code == 2
    assert words in res.output and len(res.output.strip().splitlines()) == 1


def test_grid_cli_malformed_yaml_exits_2(tmp_path):
    from modp_bench.cli import app

    bad = tmp_path / "bad.yaml"
    bad.write_text("agents: [\n")
    res = CliRunner().invoke(app, ["grid", "--grid", str(bad), "--check"])
    assert res.exit_code == 2 and str(bad) in res.output


def test_doctor_reports_unregistered_robot(write_grid):
    from modp_bench.doctor import check_agent_assets

    rows = check_agent_assets(write_grid(lambda g: g["agents"]["a4"].update(robot_uid="no_such_robot")))
    assert len(rows) == 1 and not rows[0].ok and "agents.a4.robot_uid" in rows[0].detail


def test_doctor_asset_rows_name_the_path(grid):
    from modp_bench.doctor import check_agent_assets

    rows = check_agent_assets(None)
    assert [r.name.split()[1] for r in rows] == list(grid.agents)
    for r in rows:
        assert "/robots/" in r.detail  # where it looked (pass) or what is missing (fail)
