"""A method brought by a user: one Python file and one YAML in a folder of $MODP_BASELINES (docs/plugins.md)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
import yaml
from helpers import TINY_TRAIN, collect_tiny, run_args, run_cli
from typer.testing import CliRunner

from modp_bench.cli import app
from modp_bench.errors import BenchError

POLICY_PY = """
from dataclasses import dataclass

import torch
from torch import nn

from modp_bench.models.keyed import chunk_output, keyed_heads, keyed_modules, mean_cell_loss
from modp_bench.policies import register_policy


@dataclass
class LinearConfig:
    horizon: int = 1
    width: int = 16
    smooth_l1_beta: float = 0.05


class LinearPolicy(nn.Module):
    def __init__(self, cfg, agent_dims, env_dims, action_dims, sharing=None):
        super().__init__()
        if cfg.width < 1:
            raise ValueError("width must be positive")
        self.cfg, self.action_dims = cfg, dict(action_dims)
        w = cfg.width
        self.agent_in = keyed_modules(agent_dims, sharing and sharing["agent"], lambda d: nn.Linear(d, w))
        self.env_in = keyed_modules(env_dims, sharing and sharing["env"], lambda d: nn.Linear(d, w))
        self.heads = keyed_heads(action_dims, sharing and sharing["heads"], cfg.horizon, lambda n: nn.Linear(w, n))

    def forward(self, agent_obs, env_obs, agent, env):
        h = torch.relu(self.agent_in[agent](agent_obs) + self.env_in[env](env_obs))
        return chunk_output(self.heads[agent](h), self.cfg.horizon, self.action_dims[agent])

    def compute_loss(self, batches):
        preds = [self(b["agent_obs"], b["env_obs"], b["agent"], b["env"]) for b in batches]
        return mean_cell_loss(preds, batches, self.cfg.smooth_l1_beta)


@register_policy("throwaway-linear", LinearConfig)
def build(cfg, dims, sharing):
    return LinearPolicy(cfg, *dims, sharing=sharing)
"""


@pytest.fixture
def user_methods(tmp_path: Path, monkeypatch) -> Path:
    d = tmp_path / "my_methods"
    d.mkdir()
    (d / "linear_policy.py").write_text(POLICY_PY)
    method = {
        "method": "throwaway",
        "policy": "throwaway-linear",
        "plugin": "linear_policy.py",
        "extends": "mlp",
        "description": "a linear policy from a user's folder",
        "model_size": "default",
        "model_sizes": {"default": {"horizon": 1, "width": 16, "smooth_l1_beta": 0.05}},
    }
    (d / "throwaway.yaml").write_text(yaml.safe_dump(method, sort_keys=False))
    monkeypatch.setenv("MODP_BASELINES", str(d))
    return d


def test_a_user_method_resolves_through_the_search_path(user_methods: Path) -> None:
    from modp_bench.methods import known_methods, resolve_method
    from modp_bench.policies import check_model, registered_policies

    assert "throwaway" in known_methods() and "hpt" in known_methods()
    cfg, path = resolve_method("throwaway", "quick")
    assert path == user_methods / "throwaway.yaml"
    assert "throwaway-linear" in registered_policies()
    assert cfg["interface"] == "shared" and cfg["train"]["batch_per_cell"] == 64  # from mlp.yaml
    check_model(cfg["policy"], cfg["model"], path)
    with pytest.raises(BenchError, match="unknown key") as err:
        check_model(cfg["policy"], {**cfg["model"], "depth": 3}, path)
    assert err.value.field == "model.depth"
    with pytest.raises(BenchError, match="width must be positive"):
        check_model(cfg["policy"], {**cfg["model"], "width": 0}, path)


def test_bad_plugins_are_one_line_errors(user_methods: Path, tmp_path: Path) -> None:
    raw = yaml.safe_load((user_methods / "throwaway.yaml").read_text())
    cases = [
        ({"plugin": "missing.py"}, "plugin file"),
        ({"plugin": 3}, "expected the name of a .py file"),
        ({"plugin": "broken.py"}, "importing"),
        ({"policy": "nosuch"}, "expected one of"),
    ]
    (user_methods / "broken.py").write_text("raise RuntimeError('my bug')\n")
    for i, (edit, msg) in enumerate(cases):
        name = f"bad{i}"
        (user_methods / f"{name}.yaml").write_text(yaml.safe_dump({**raw, "method": name, **edit}))
        out = tmp_path / f"runs{i}"
        r = CliRunner().invoke(app, ["run", "--method", name, "--out", str(out)])
        assert r.exit_code == 2 and msg in r.output and "Traceback" not in r.output, (edit, r.output)
        assert len(r.output.strip().splitlines()) <= 3, r.output  # one message (rich may wrap it)
        assert not out.exists()


def test_a_method_extending_a_plugin_method_from_another_folder(user_methods: Path, tmp_path: Path, monkeypatch):
    from modp_bench.methods import resolve_method

    other = tmp_path / "other_methods"
    other.mkdir()
    (other / "throwaway-wide.yaml").write_text(
        yaml.safe_dump({"method": "throwaway-wide", "extends": "throwaway", "model": {"width": 32}})
    )
    monkeypatch.setenv("MODP_BASELINES", os.pathsep.join([str(other), str(user_methods)]))
    cfg, path = resolve_method("throwaway-wide", "quick")
    assert path.parent == other and cfg["policy"] == "throwaway-linear" and cfg["model"]["width"] == 32


def test_sweep_sees_user_methods(user_methods: Path) -> None:
    from modp_bench.sweep import parse_methods

    assert parse_methods("hpt,throwaway") == ["hpt", "throwaway"]


@pytest.mark.sim
def test_a_user_method_runs_end_to_end_through_the_cli(tiny, user_methods: Path) -> None:
    collect_tiny(tiny, "a4:e4,a4:e5,a5:e4")
    r = run_cli(*run_args(tiny, "throwaway"), *TINY_TRAIN)
    assert r.returncode == 0, r.stderr[-3000:]
    run = tiny["out"] / "canonical" / "cross-domain" / "throwaway" / "seed0"
    m = json.loads((run / "metrics.json").read_text())
    assert m["method"] == "throwaway" and m["cells"]["a5:e5"]["episodes"] == 2
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    assert cfg["policy"] == "throwaway-linear" and cfg["plugin"] == "linear_policy.py"
    # a plugin method with a base run of its own policy continues that run's weights (as hpt-equal-steps does hpt)
    (user_methods / "throwaway-more.yaml").write_text(
        "method: throwaway-more\nextends: throwaway\nbase_method: throwaway\n"
    )
    r = run_cli(*run_args(tiny, "throwaway-more"), *TINY_TRAIN)
    assert r.returncode == 0, r.stderr[-3000:]
    more = tiny["out"] / "canonical" / "cross-domain" / "throwaway-more" / "seed0"
    assert json.loads((more / "metrics.json").read_text())["complete"]
    rep = run_cli("report", "--runs", str(tiny["out"]), "--out", str(tiny["out"] / "report"))
    assert rep.returncode == 0, rep.stderr[-3000:]
    assert "throwaway" in (tiny["out"] / "report" / "leaderboard.md").read_text()


@pytest.mark.metaworld
def test_a_user_method_runs_on_metaworld(user_methods: Path, tmp_path: Path) -> None:
    demos, runs = tmp_path / "mw_demos", tmp_path / "mw_runs"
    task = "door-open-v3"
    r = run_cli("collect", "--suite", "metaworld", "--tasks", task, "--episodes", "2", "--out", str(demos))
    assert r.returncode == 0, r.stderr[-3000:]
    r = run_cli(
        "run", "--suite", "metaworld", "--method", "throwaway", "--tasks", task, "--demos", str(demos),
        "--out", str(runs), "--episodes", "1", "--steps", "2", "--set", "eval.max_steps=20",
    )  # fmt: skip
    assert r.returncode == 0, r.stderr[-3000:]
    m = json.loads((runs / "scratch" / "throwaway" / "seed0" / "metrics.json").read_text())
    assert m["suite"] == "metaworld" and m["method"] == "throwaway" and m["cells"][task]["episodes"] == 1


@pytest.mark.sim
def test_bench_train_times_a_user_method(user_methods: Path, tmp_path: Path) -> None:
    bad = run_cli("bench", "train", "--methods", "throwaway,nosuch", "--steps", "1", "--out", str(tmp_path / "b0"))
    assert bad.returncode == 2 and "nosuch" in bad.stderr and "Traceback" not in bad.stderr
    assert not (tmp_path / "b0").exists()
    r = run_cli("bench", "train", "--methods", "throwaway", "--steps", "1", "--out", str(tmp_path / "b1"))
    assert r.returncode == 0, r.stderr[-3000:]
    rows = [line for line in (tmp_path / "b1" / "bench_train.md").read_text().splitlines() if line.startswith("| ")]
    assert [row.split(" | ")[0] for row in rows[1:]] == ["| throwaway"]
