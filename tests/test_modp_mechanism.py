"""The mechanism check (docs/method.md): MoDP evaluated again under uniform and wrong-pair routing, and the chance
levels of the prototype diagnostics — on tiny models, no simulator."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from test_modp import SMALL, TRAIN_CELLS, dataset, modp, obs, random_masks

from modp_bench.diagnostics import nmi, nmi_chance, prototype_diagnostics, purity, purity_chance
from modp_bench.models import routing as R
from modp_bench.models.modp import MoDPPolicy

HELD_OUT = ("a2", "e2")


def prepared(**over) -> MoDPPolicy:
    """A prepared MoDP (training cells marked, their mean embeddings filled) with distinct random masks."""
    m = modp(**over)
    m.prepare(dataset())
    if m.cfg.policy_prototypes:
        random_masks(m)
    return m.eval()


def pair_forward(m: MoDPPolicy, ao, eo, agent: str, env: str, pair: int) -> torch.Tensor:
    """π_kl(x): π_base with pair ``pair``'s masked FFN weights (forward_naive's term)."""
    weights = [(w1[0], w2[0]) for w1, w2 in m._ffn_weights(torch.tensor([pair]))]
    return m.base(ao, eo, agent, env, ffn_weights=weights)


def snapshot(m: MoDPPolicy) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in m.state_dict().items()}


def assert_same_state(before: dict[str, torch.Tensor], m: MoDPPolicy) -> None:
    after = m.state_dict()
    assert sorted(after) == sorted(before)
    for k, v in before.items():
        assert torch.equal(v, after[k]), k


def wp_of_mean(m: MoDPPolicy, cell: tuple[str, str]) -> torch.Tensor:
    a, e = m.agent_index[cell[0]], m.env_index[cell[1]]
    return m._routing(m.aepd.encode(m.cell_x_mean[a, e].unsqueeze(0)))[0]


# -- uniform -------------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "over", [{"route_topk": 2}, {"route_topk": 0}, {"route_topk": 0, "route_impl": "naive"}], ids=str
)
def test_uniform_is_the_equal_weight_mixture_over_all_pairs(over: dict) -> None:
    m = prepared(**over)
    p = m.cfg.num_pairs
    for agent, env in [HELD_OUT, TRAIN_CELLS[0]]:
        ao, eo = obs(agent, env, n=5)
        with torch.no_grad():
            learned = m(ao, eo, agent, env)
            by_hand = sum(pair_forward(m, ao, eo, agent, env, q) for q in range(p)) / p
            with m.evaluation_variants()["uniform"]:
                uniform = m(ao, eo, agent, env)
                first = m.act(ao, eo, agent, env)
        assert torch.allclose(uniform, by_hand, atol=1e-5)
        assert torch.allclose(first, by_hand[:, 0], atol=1e-5)
        assert not torch.allclose(uniform, learned, atol=1e-4)  # the routing matters with distinct masks


# -- wrong pair ----------------------------------------------------------------------------------------------
def test_wrong_pair_routes_by_another_training_cells_mean() -> None:
    m = prepared(route_topk=2)
    train = sorted(TRAIN_CELLS)
    with m.evaluation_variants()["wrong_pair"], torch.no_grad():
        for cell in [HELD_OUT, *TRAIN_CELLS]:
            agent, env = cell
            ao, eo = obs(agent, env, n=6, seed=7)
            tokens = m._tokens(ao, eo, agent, env)
            x = m.embedding(tokens)
            segments = [(0, 6, agent, env)]
            used = m._route(m.aepd.encode(x), segments, tokens)
            chosen = tuple(m.wrong_pair_of[f"{agent}:{env}"].split(":"))
            # the weights used: wp(x̄_c') for every sample
            assert torch.allclose(used, wp_of_mean(m, chosen).expand(6, -1), atol=1e-6)
            # c' is another training cell, sharing neither agent nor env when one such exists
            others = [c for c in train if c != cell]
            disjoint = [c for c in others if c[0] != agent and c[1] != env]
            assert chosen in (disjoint or others)
            if disjoint:
                assert chosen[0] != agent and chosen[1] != env
            # ... and the farthest of the candidates in total variation from the batch mean's weights
            own = m._routing(m.aepd.encode(x.mean(0, keepdim=True)))[0]
            tv = {c: float(0.5 * (wp_of_mean(m, c) - own).abs().sum()) for c in (disjoint or others)}
            assert tv[chosen] == pytest.approx(max(tv.values()), abs=1e-6)
            assert m.variant_info()["wrong_pair_tv"][f"{agent}:{env}"] == pytest.approx(tv[chosen], abs=1e-5)
            # the output: top-k of those fixed weights, mixed as usual
            idx, kept, _ = R.topk_pairs(used, m.cfg.route_topk)
            subs = {int(q): pair_forward(m, ao, eo, agent, env, int(q)) for q in idx.unique()}
            by_hand = torch.stack(
                [sum(kept[i, j] * subs[int(idx[i, j])][i] for j in range(idx.shape[1])) for i in range(6)]
            )
            assert torch.allclose(m(ao, eo, agent, env), by_hand, atol=1e-5)
    info = m.variant_info()
    json.dumps(info)
    assert info["wrong_pair_of"]["a2:e2"] == "a1:e1"  # the only training cell sharing neither
    assert set(info["wrong_pair_of"]) == {"a2:e2", "a1:e1", "a1:e2", "a2:e1"}


def test_wrong_pair_choice_is_fixed_within_a_with_and_follows_compute_loss() -> None:
    m = prepared(route_topk=0)
    batches = dataset().sample(9, torch.Generator().manual_seed(0))
    variants = m.evaluation_variants()

    def action_loss(b: list[dict]) -> float:
        return m.compute_loss(b)[1]["action_loss"]

    with torch.no_grad():
        learned = action_loss(batches)
        with variants["wrong_pair"]:
            wrong = action_loss(batches)
            mapping = dict(m.wrong_pair_of)
            again = action_loss(dataset().sample(9, torch.Generator().manual_seed(1)))
            assert m.wrong_pair_of == mapping and np.isfinite(again)  # first batch's choice kept
        with variants["wrong_pair"]:  # a manager can be entered again
            assert action_loss(batches) == pytest.approx(wrong, rel=1e-6)
        assert action_loss(batches) == learned
    assert wrong != learned


# -- nothing changes ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("over", [{}, {"route_topk": 0}, {"agent_env_prototypes": False}], ids=str)
@pytest.mark.parametrize("mode", ["uniform", "wrong_pair"])
def test_variants_leave_the_state_and_the_learned_routing_unchanged(mode: str, over: dict) -> None:
    m = prepared(**over)
    ao, eo = obs(*HELD_OUT)
    batches = dataset().sample(9, torch.Generator().manual_seed(0))
    with torch.no_grad():
        learned = m(ao, eo, *HELD_OUT)
    before = snapshot(m)
    variant = m.evaluation_variants()[mode]
    with torch.no_grad(), variant:
        assert m._route_mode == mode
        m(ao, eo, *HELD_OUT)
        m.compute_loss(batches)
    # in training mode with gradients on, nothing is tracked either (Eq. 12 window, routing mass, cell means)
    m.train()
    with variant:
        loss, _ = m.compute_loss(batches)
        loss.backward()
        with m.evaluation_variants()["uniform"]:  # nested: the inner one's exit restores the outer
            pass
        assert m._route_mode == mode
    m.eval()
    with pytest.raises(RuntimeError, match="boom"), variant:
        raise RuntimeError("boom")  # an error inside still restores the routing
    assert m._route_mode is None
    assert_same_state(before, m)
    with torch.no_grad():
        assert torch.equal(m(ao, eo, *HELD_OUT), learned)


def test_no_policy_prototypes_has_no_variants_and_the_gate_ablation_has_both() -> None:
    assert prepared(policy_prototypes=False).evaluation_variants() == {}
    m = prepared(agent_env_prototypes=False)
    assert set(m.evaluation_variants()) == {"uniform", "wrong_pair"}
    ao, eo = obs(*HELD_OUT)
    with torch.no_grad(), m.evaluation_variants()["wrong_pair"]:
        m(ao, eo, *HELD_OUT)
    assert m.variant_info()["wrong_pair_of"] == {"a2:e2": "a1:e1"}


def test_modp_from_base_defaults_expose_the_variants() -> None:
    m = MoDPPolicy.from_base(modp().base, SMALL)
    assert list(m.evaluation_variants()) == ["uniform", "wrong_pair"]
    assert m.variant_info() == {"wrong_pair_of": {}, "wrong_pair_tv": {}}


# -- chance levels -------------------------------------------------------------------------------------------
def test_chance_levels_of_nmi_and_purity() -> None:
    rng = np.random.default_rng(5)
    labels = [f"l{i}" for i in rng.integers(0, 3, size=3000)]
    clusters = rng.integers(0, 4, size=3000)
    assert nmi_chance(labels, clusters) == pytest.approx(0.0, abs=5e-3)
    assert nmi(labels, clusters) == pytest.approx(nmi_chance(labels, clusters), abs=5e-3)  # random is chance
    aligned = np.array([int(x[1]) for x in labels])
    assert nmi(labels, aligned) == pytest.approx(1.0) and nmi_chance(labels, aligned) < 5e-3
    assert nmi_chance(labels, clusters) == nmi_chance(labels, clusters)  # fixed seed
    # few samples: far from 0 by chance alone
    assert nmi_chance(["a", "a", "b", "b"], np.array([0, 1, 2, 3])) > 0.5
    hand = ["x", "x", "x", "y"]
    assert purity_chance(hand) == pytest.approx(0.75)
    assert purity(hand, np.zeros(4, dtype=int)) == pytest.approx(purity_chance(hand))
    assert purity_chance(["a", "b", "c", "c", "c"]) == pytest.approx(0.6)


def test_prototype_diagnostics_report_chance_levels_beside_the_scores() -> None:
    agents = ["a1"] * 6 + ["a2"] * 2
    envs = ["e1", "e2"] * 4
    wa = np.eye(3)[[0] * 6 + [2] * 2]
    we = np.eye(3)[[1, 0] * 4]
    d = prototype_diagnostics(wa, we, agents, envs)
    for key in ("agent_purity", "env_purity"):
        assert set(d[key]) == {"nmi", "nmi_chance", "purity", "purity_chance", "consistency"}
    assert d["agent_purity"]["purity_chance"] == pytest.approx(0.75)
    assert d["env_purity"]["purity_chance"] == pytest.approx(0.5)
    assert d["agent_purity"]["nmi"] == pytest.approx(1.0) and d["agent_purity"]["nmi_chance"] < 1.0
    leak = d["leakage"]
    assert set(leak) == {
        "agent_prototypes_vs_env_nmi",
        "agent_prototypes_vs_env_nmi_chance",
        "env_prototypes_vs_agent_nmi",
        "env_prototypes_vs_agent_nmi_chance",
    }
    assert leak["agent_prototypes_vs_env_nmi_chance"] == pytest.approx(nmi_chance(envs, wa.argmax(1)), abs=1e-6)
    # one label everywhere: NMI is 1 and so is its chance level (nothing to learn from it)
    one = prototype_diagnostics(wa[:4], we[:4], ["a1"] * 4, ["e1"] * 4)
    assert one["agent_purity"]["nmi"] == one["agent_purity"]["nmi_chance"] == 1.0
    assert one["env_purity"]["purity_chance"] == 1.0


def test_policy_diagnostics_carry_the_chance_levels() -> None:
    m = prepared()
    batches = [(a, e, *obs(a, e, n=6, seed=i)) for i, (a, e) in enumerate([*TRAIN_CELLS, HELD_OUT])]
    d = m.diagnostics(batches)
    assert 0.0 <= d["agent_purity"]["nmi_chance"] <= 1.0 and d["agent_purity"]["purity_chance"] == 0.5
    assert "env_prototypes_vs_agent_nmi_chance" in d["leakage"]
    json.dumps(d)
