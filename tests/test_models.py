"""Shapes of the HPT policy's stems, trunk and heads for every agent and env of the grid, and the batched
multi-cell forward used in training against the per-cell forward."""

from __future__ import annotations

import pytest
import torch

from modp_bench.grid.config import load_grid
from modp_bench.methods import resolve_method
from modp_bench.models.hpt import HPTPolicy, ModelConfig

# Measured with cell_dims (test_dims_match_the_simulator checks them): agent part = qpos + qvel + tcp pose,
# env part = the task extras; Fetch's pd_ee_delta_pose action is 12-D, the fixed arms' 7-D.
AGENT_DIMS = {"a1": 37, "a2": 37, "a3": 37, "a4": 31, "a5": 25}
ACTION_DIMS = {"a1": 12, "a2": 12, "a3": 12, "a4": 7, "a5": 7}
ENV_DIMS = {"e1": 11, "e2": 11, "e3": 11, "e4": 10, "e5": 14}


def _sizes() -> dict[str, dict]:
    cfg, _ = resolve_method("hpt", "quick")
    small, _ = resolve_method("hpt", "paper")
    return {"default": cfg["model"], "small": small["model"]}


def test_grid_ids_are_the_documented_ones() -> None:
    grid = load_grid()
    assert sorted(grid.agents) == sorted(AGENT_DIMS) and sorted(grid.envs) == sorted(ENV_DIMS)


@pytest.mark.parametrize("size", ["default", "small"])
def test_shapes_for_every_agent_and_env(size: str) -> None:
    m = ModelConfig(**_sizes()[size])
    if size == "small":  # HPT-Small
        assert (m.d_model, m.n_blocks, m.n_heads) == (128, 16, 8)
    torch.manual_seed(0)
    policy = HPTPolicy(m, AGENT_DIMS, ENV_DIMS, ACTION_DIMS).eval()
    b = 3
    for agent, da in AGENT_DIMS.items():
        tok = policy.agent_stems[agent](torch.randn(b, da))
        assert tok.shape == (b, m.n_latents, m.d_model)
    for env, de in ENV_DIMS.items():
        assert policy.env_stems[env](torch.randn(b, de)).shape == (b, m.n_latents, m.d_model)
    for agent in AGENT_DIMS:
        for env in ENV_DIMS:
            a, e = torch.randn(b, AGENT_DIMS[agent]), torch.randn(b, ENV_DIMS[env])
            tokens = policy.tokens(a, e, agent, env)
            assert tokens.shape == (b, 2 * m.n_latents, m.d_model)
            assert policy.trunk(tokens).shape == (b, m.d_model)
            out = policy(a, e, agent, env)
            assert out.shape == (b, m.horizon, ACTION_DIMS[agent])
            assert out.abs().max() < 1.0  # tanh range
            assert policy.act(a, e, agent, env).shape == (b, ACTION_DIMS[agent])


def test_batched_cell_forward_matches_per_cell_forward() -> None:
    torch.manual_seed(0)
    m = ModelConfig(**_sizes()["default"])
    policy = HPTPolicy(m, AGENT_DIMS, ENV_DIMS, ACTION_DIMS)
    cells = [("a1", "e1"), ("a1", "e4"), ("a4", "e1"), ("a5", "e5"), ("a4", "e4")]
    batches = [
        {
            "agent": a,
            "env": e,
            "agent_obs": torch.randn(n, AGENT_DIMS[a]),
            "env_obs": torch.randn(n, ENV_DIMS[e]),
            "actions": torch.rand(n, m.horizon, ACTION_DIMS[a]) * 2 - 1,
            "valid": torch.rand(n, m.horizon) > 0.2,
        }
        for n, (a, e) in zip([2, 3, 1, 4, 2], cells, strict=True)
    ]
    batched = policy.forward_cells(batches)
    for b, y in zip(batches, batched, strict=True):
        assert torch.allclose(y, policy(b["agent_obs"], b["env_obs"], b["agent"], b["env"]), atol=1e-5)
    loss, logs = policy.compute_loss(batches)
    per_cell = torch.stack(
        [
            policy.action_loss(policy(b["agent_obs"], b["env_obs"], b["agent"], b["env"]), b["actions"], b["valid"])
            for b in batches
        ]
    ).mean()
    assert torch.allclose(loss, per_cell, atol=1e-6) and logs["loss"] == pytest.approx(float(per_cell), abs=1e-6)
    loss.backward()
    assert all(p.grad is not None for p in policy.trunk.parameters())


@pytest.mark.sim
def test_dims_match_the_simulator() -> None:
    """One cell per agent and one per env suffices: the agent part depends only on the agent, the env part only
    on the env (docs/architecture.md)."""
    from modp_bench.grid.make import cell_dims

    grid = load_grid()
    for agent in grid.agents:
        d = cell_dims(grid, agent, "e4")
        assert (d["agent_obs"], d["action"]) == (AGENT_DIMS[agent], ACTION_DIMS[agent]), agent
    for env in grid.envs:
        assert cell_dims(grid, "a5", env)["env_obs"] == ENV_DIMS[env], env
    # and a policy built from the measured dims runs on a real observation of a held-out-style cell
    d = cell_dims(grid, "a4", "e5")
    policy = HPTPolicy(ModelConfig(**_sizes()["default"]), {"a4": d["agent_obs"]}, {"e5": d["env_obs"]}, {"a4": 7})
    assert policy(torch.randn(1, d["agent_obs"]), torch.randn(1, d["env_obs"]), "a4", "e5").shape == (1, 8, 7)


# -- shared stems and heads, the MLP policy, the registry ---------------------------------------------------
SHARING = {
    "agent": {"a1": "robot", "a4": "robot"},
    "env": {"e1": "drawer", "e4": "push"},
    "heads": {"a1": [["ee", 7], ["fetch", 5]], "a4": [["ee", 7]]},
}


def _cell_batches(per_cell: int = 3) -> list[dict]:
    g = torch.Generator().manual_seed(0)
    out = []
    for a, e in (("a1", "e1"), ("a4", "e1"), ("a4", "e4"), ("a1", "e4")):
        n = 12 if a == "a1" else 7
        out.append(
            {
                "agent": a,
                "env": e,
                "agent_obs": torch.randn(per_cell, 7, generator=g),
                "env_obs": torch.randn(per_cell, 6, generator=g),
                "actions": torch.rand(per_cell, 2, n, generator=g) * 2 - 1,
                "valid": torch.ones(per_cell, 2, dtype=torch.bool),
            }
        )
    return out


@pytest.mark.parametrize("policy", ["hpt", "mlp"])
def test_shared_modules_are_one_object_and_batched_forward_matches(policy: str) -> None:
    from modp_bench.policies import build_policy_model

    model = {"hpt": {"d_model": 32, "n_blocks": 1, "n_heads": 4, "horizon": 2}, "mlp": {"width": 32, "horizon": 2}}
    dims = ({"a1": 7, "a4": 7}, {"e1": 6, "e4": 6}, {"a1": 12, "a4": 7})
    torch.manual_seed(0)
    p = build_policy_model(policy, model[policy], dims, SHARING)
    stems = p.agent_stems if policy == "hpt" else p.agent_in
    assert stems["a1"] is stems["a4"]
    assert p.heads["a1"].parts[0] is p.heads["a4"]  # the shared end-effector head
    batches = _cell_batches()
    batched = p.forward_cells(batches)
    for b, y in zip(batches, batched, strict=True):
        assert y.shape == b["actions"].shape
        assert torch.allclose(y, p(b["agent_obs"], b["env_obs"], b["agent"], b["env"]), atol=1e-6)
    loss, _ = p.compute_loss(batches)
    loss.backward()
    shared = p.heads["a4"][0].weight if policy == "hpt" else p.heads["a4"].weight
    assert shared.grad is not None and shared.grad.abs().sum() > 0


def test_unknown_policy_and_bad_model_values_are_one_line() -> None:
    from modp_bench.errors import BenchError
    from modp_bench.policies import build_policy_model

    dims = ({"a4": 7}, {"e4": 6}, {"a4": 7})
    with pytest.raises(BenchError, match="policy: unknown policy 'nope'"):
        build_policy_model("nope", {}, dims, None, "x.yaml")
    with pytest.raises(BenchError, match="model.width: expected int"):
        build_policy_model("mlp", {"width": "wide"}, dims, None, "x.yaml")
    with pytest.raises(BenchError, match="not divisible"):
        build_policy_model("hpt", {"d_model": 30, "n_heads": 4}, dims, None, "x.yaml")
