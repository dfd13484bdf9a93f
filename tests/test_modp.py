"""MoDP (paper §4): AEPD equations, PPD masks, DPR routing, hooks, checkpoints — on tiny models, no simulator."""

from __future__ import annotations

import io

import numpy as np
import pytest
import torch
from helpers import TINY_TRAIN, Ep, collect_tiny, run_args, run_cli, stable

from modp_bench.data.dataset import ChunkDataset
from modp_bench.diagnostics import nmi, prototype_diagnostics, purity, write_heatmap
from modp_bench.errors import BenchError
from modp_bench.models import aepd as A
from modp_bench.models import ppd
from modp_bench.models import routing as R
from modp_bench.models.hpt import HPTPolicy, ModelConfig
from modp_bench.models.modp import MoDPConfig, MoDPPolicy

AGENTS = {"a1": (5, 3), "a2": (6, 2)}  # obs dim, action dim
ENVS = {"e1": 3, "e2": 4}
TRAIN_CELLS = [("a1", "e1"), ("a1", "e2"), ("a2", "e1")]  # (a2, e2) is held out
TINY = ModelConfig(
    d_model=16, n_blocks=2, n_heads=2, n_latents=2, n_input_tokens=2, stem_hidden=16, head_hidden=16, horizon=3
)
SMALL = {"num_prototypes": 3, "proto_dim": 8, "encoder_hidden": 16, "aepd_warmup_steps": 5, "prepare_batch_size": 12}


def dataset(seed: int = 0) -> ChunkDataset:
    """Episodes whose actions are a fixed function of the observation (learnable)."""
    rng = np.random.default_rng(seed)
    eps = {}
    for a, e in TRAIN_CELLS:
        da, na = AGENTS[a]
        de = ENVS[e]
        w = rng.normal(size=(da + de, na)) / np.sqrt(da + de)
        cell = []
        for i in range(3):
            ao, eo = rng.normal(size=(10, da)), rng.normal(size=(10, de))
            cell.append(Ep(ao, eo, np.tanh(np.concatenate([ao, eo], 1) @ w), seed=i))
        eps[(a, e)] = cell
    return ChunkDataset(eps, horizon=TINY.horizon, val_episodes=0)


def base_policy(seed: int = 0) -> HPTPolicy:
    torch.manual_seed(seed)
    return HPTPolicy(TINY, {a: d for a, (d, _) in AGENTS.items()}, ENVS, {a: n for a, (_, n) in AGENTS.items()})


def modp(**over) -> MoDPPolicy:
    torch.manual_seed(1)
    return MoDPPolicy.from_base(base_policy(), {**SMALL, **over})


def random_masks(m: MoDPPolicy, keep: float = 0.5, seed: int = 2) -> None:
    g = torch.Generator().manual_seed(seed)
    for key, _, _ in m._matrices:
        mask = m.masks(key)
        mask.copy_(torch.rand(mask.shape, generator=g) < keep)


def obs(agent: str, env: str, n: int = 4, seed: int = 3) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return torch.randn(n, AGENTS[agent][0], generator=g), torch.randn(n, ENVS[env], generator=g)


# -- AEPD (Eq. 2-7) -----------------------------------------------------------------------------------------
def test_eq2_eq3_convex_combination_of_prototype_columns() -> None:
    torch.manual_seed(0)
    P, z = torch.randn(8, 5), torch.randn(7, 8)
    w = A.prototype_weights(P, z)
    assert (w >= 0).all() and torch.allclose(w.sum(-1), torch.ones(7))
    zt = A.prototype_features(P, w)
    assert torch.allclose(zt, sum(w[:, k : k + 1] * P[:, k] for k in range(5)), atol=1e-6)
    # a feature strongly aligned with one column is (almost) that column
    sharp = A.prototype_features(P, A.prototype_weights(P, 100 * P[:, 2].unsqueeze(0)))
    assert torch.allclose(sharp[0], P[:, 2], atol=1e-3)


def test_eq5_orthogonality_loss() -> None:
    a = torch.tensor([[1.0, 0.0, 0.0], [0.0, 2.0, 0.0]])
    b = torch.tensor([[0.0, 3.0, 0.0], [0.0, 0.0, -1.0]])
    assert float(A.orthogonality_loss(a, b)) == 0.0
    assert float(A.orthogonality_loss(a, -2 * a)) == pytest.approx(1.0)
    with pytest.raises(ValueError):
        A.orthogonality_loss(torch.randn(2, 3), torch.randn(2, 4))


def test_eq6_as_printed_has_zero_gradient_and_the_shipped_term_does_not() -> None:
    torch.manual_seed(0)
    logits_a = torch.randn(5, 6, requires_grad=True)
    logits_e = torch.randn(5, 6, requires_grad=True)
    wa, we = torch.softmax(logits_a, -1), torch.softmax(logits_e, -1)
    printed = A.sparsity_loss(wa, we, "l1_as_printed")
    assert float(printed.detach()) == pytest.approx(2.0, abs=1e-6)  # ‖softmax‖₁ ≡ 1
    ga, ge = torch.autograd.grad(printed, [logits_a, logits_e])
    assert ga.abs().max() < 1e-6 and ge.abs().max() < 1e-6
    wa, we = torch.softmax(logits_a, -1), torch.softmax(logits_e, -1)
    shipped = A.sparsity_loss(wa, we, "entropy")
    ga, ge = torch.autograd.grad(shipped, [logits_a, logits_e])
    assert ga.abs().max() > 1e-3 and ge.abs().max() > 1e-3
    onehot, uniform = torch.eye(4)[:2], torch.full((2, 4), 0.25)
    assert float(A.sparsity_entropy(onehot, onehot)) == pytest.approx(0.0, abs=1e-6)
    assert float(A.sparsity_entropy(uniform, uniform)) == pytest.approx(2.0, abs=1e-5)
    with pytest.raises(ValueError):
        A.sparsity_loss(wa, we, "l0")


def test_compositional_term_uses_training_cells_only() -> None:
    # cells in the batch: (a0,e0), (a0,e1), (a1,e0); (a1,e1) is not a training cell
    agent_idx, env_idx = torch.tensor([0, 0, 1]), torch.tensor([0, 1, 0])
    train = torch.tensor([[True, True], [True, False]])
    i, j = A.compositional_pairs(agent_idx, env_idx, train)
    pairs = {(int(a), int(b)) for a, b in zip(i, j, strict=True)}
    # (c=0, c'=1): ⟨a0, e1⟩ training; (1, 0): ⟨a0, e0⟩; (2, 1): ⟨a1, e1⟩ NOT training; same-env pairs excluded
    assert pairs == {(0, 1), (1, 0), (1, 2)}
    torch.manual_seed(0)
    dec = torch.nn.Linear(8, 5)
    za, ze = torch.randn(3, 2, 4), torch.randn(3, 2, 4)
    targets = torch.randn(2, 2, 5)
    loss = A.compositional_loss(dec, za, ze, agent_idx, env_idx, targets, train)
    garbage = targets.clone()
    garbage[1, 1] = 1e6  # the held-out cell's "target" is never read
    assert torch.equal(loss, A.compositional_loss(dec, za, ze, agent_idx, env_idx, garbage, train))
    garbage[0, 1] = 1e6  # a training cell's target is
    assert float(A.compositional_loss(dec, za, ze, agent_idx, env_idx, garbage, train).detach()) > 1e6


def test_prepare_marks_only_training_cells() -> None:
    m = modp()
    m.prepare(dataset())
    seen = {(m.agents[a], m.envs[e]) for a, e in (m.cell_x_count > 0).nonzero().tolist()}
    assert seen == set(TRAIN_CELLS)


# -- PPD (Eq. 8-9, 12) --------------------------------------------------------------------------------------
def test_eq9_normalised_thresholding() -> None:
    sens = torch.tensor([[[0.0, 1.0], [4.0, 0.1]], [[2.0, 2.0], [0.01, 0.0]], [[0.0, 0.0], [0.0, 0.0]]])
    norm = ppd.normalise_sensitivity(sens)
    assert torch.allclose(norm.flatten(1).amax(1), torch.tensor([1.0, 1.0, 0.0]))
    masks = ppd.threshold_masks(norm, 0.05)
    assert masks.dtype == torch.bool
    assert masks[0].tolist() == [[False, True], [True, False]]  # 0.1/4 = 0.025 < 0.05
    assert masks[1].tolist() == [[True, True], [False, False]]  # 0.01/2 = 0.005
    assert not masks[2].any()  # an all-zero map keeps nothing
    assert torch.equal(
        ppd.connection_sensitivity(torch.tensor([-2.0, 3.0]), torch.tensor([0.5, -1.0])), torch.tensor([1.0, 3.0])
    )


def test_eq9_pair_sensitivity_equals_direct_autograd() -> None:
    """The one-pass per-sample trick gives ∂L_kl/∂W of the pair-weighted loss, checked against autograd."""
    m = modp()
    batches = dataset().sample(12, torch.Generator().manual_seed(0))
    grads = m._pair_gradients(batches)
    tokens, x, segments = m._encode_batches(batches)
    with torch.no_grad():
        wp = m._routing(m.aepd.encode(x))
    pooled = m.base.trunk(tokens.detach())
    per = torch.cat(
        [
            m._per_sample_loss(m.base.head(pooled[s:e], a), b["actions"], b["valid"]) / b["valid"].sum(-1)
            for (s, e, a, _), b in zip(segments, batches, strict=True)
        ]
    )
    for p in (0, 4, 8):
        c = wp[:, p] / wp[:, p].sum()
        w1 = m.base.trunk.blocks[1].fc1.weight
        w0 = m.base.trunk.blocks[0].fc2.weight
        g1, g0 = torch.autograd.grad((c * per).sum(), [w1, w0], retain_graph=True)
        assert torch.allclose(grads["1_fc1"][p], g1, atol=1e-6, rtol=1e-4)
        assert torch.allclose(grads["0_fc2"][p], g0, atol=1e-6, rtol=1e-4)


def test_prepare_sets_thresholded_masks() -> None:
    m = modp(gamma=0.05)
    log = m.prepare(dataset())
    keep = m.mask_keep_fraction()
    assert 0.0 < keep < 1.0 and log["mask_keep"] == pytest.approx(keep)
    for key, _, _ in m._matrices:
        soft = getattr(m, f"soft_{key}")
        assert torch.equal(m.masks(key), soft > 0.05)
        assert torch.allclose(soft.flatten(1).amax(1), torch.ones(soft.shape[0]))  # max-normalised per pair
    assert bool(m.prepared)
    assert {"base_loss", "initial_loss", "warmup_aepd_loss_first", "warmup_aepd_loss_last"} <= set(log)


def test_eq12_update_stays_in_unit_interval_and_follows_relevance() -> None:
    torch.manual_seed(0)
    soft, norm = torch.rand(3, 4, 5), torch.rand(3, 4, 5)
    before = soft.clone()
    out = ppd.momentum_update(soft, norm, 0.9, torch.tensor([1.0, 0.5, 0.0]))
    assert out.min() >= 0 and out.max() <= 1
    assert torch.allclose(out[0], 0.9 * before[0] + 0.1 * norm[0])
    assert torch.allclose(out[1], 0.95 * before[1] + 0.05 * norm[1])
    assert torch.equal(out[2], before[2])  # a pair routed nothing keeps its mask


def test_after_step_moves_masks_with_the_gradient_window() -> None:
    m = modp(mask_update_every=2, mask_momentum=0.0, route_topk=2)
    ds = dataset()
    m.prepare(ds)
    before = {k: m.masks(k).clone() for k, _, _ in m._matrices}
    opt = torch.optim.SGD(m.parameters(), lr=0.0)  # weights fixed: only the mask update changes anything
    g = torch.Generator().manual_seed(0)
    for step in (1, 2):
        loss, _ = m.compute_loss(ds.sample(12, g))
        opt.zero_grad()
        loss.backward()
        if step == 1:
            acc = m.gacc_1_fc1.clone()
            assert acc.abs().sum() > 0 and float(m.gacc_mass.sum()) > 0
        m.after_step(step)
    assert float(m.gacc_mass.sum()) == 0 and float(m.gacc_1_fc1.abs().sum()) == 0  # window consumed
    assert any(not torch.equal(before[k], m.masks(k)) for k in before)
    for key, _, _ in m._matrices:
        soft = getattr(m, f"soft_{key}")
        assert soft.min() >= 0 and soft.max() <= 1 and torch.equal(m.masks(key), soft > m.cfg.gamma)


def test_eq12_window_accumulates_with_a_frozen_trunk() -> None:
    m = modp()
    for p in m.base.trunk.parameters():
        p.requires_grad_(False)
    loss, _ = m.compute_loss(dataset().sample(12, torch.Generator().manual_seed(0)))
    loss.backward()
    assert float(m.gacc_0_fc1.abs().sum()) > 0 and m.base.trunk.blocks[0].fc1.weight.grad is None


# -- DPR (Eq. 10) -------------------------------------------------------------------------------------------
@pytest.mark.parametrize("topk", [0, 2])
def test_eq10_all_ones_masks_reproduce_base(topk: int) -> None:
    m = modp(route_topk=topk)  # fresh masks are all ones
    ao, eo = obs("a2", "e2")  # a held-out cell
    with torch.no_grad():
        assert torch.allclose(m(ao, eo, "a2", "e2"), m.base(ao, eo, "a2", "e2"), atol=1e-6)


@pytest.mark.parametrize("topk", [0, 2])
def test_eq10_one_hot_weights_reproduce_a_single_sub_policy(topk: int) -> None:
    m = modp(route_topk=topk)
    random_masks(m)
    ao, eo = obs("a1", "e2")
    k, l_env, K = 2, 1, m.cfg.num_prototypes
    tokens = m._tokens(ao, eo, "a1", "e2")
    enc = m.aepd.encode(m.embedding(tokens))
    enc["w_a"] = torch.eye(K)[k].expand(ao.shape[0], K)
    enc["w_e"] = torch.eye(K)[l_env].expand(ao.shape[0], K)
    with torch.no_grad():
        pred = m._actions(tokens, enc, [(0, ao.shape[0], "a1", "e2")])[0][0]
        pair = torch.tensor([k * K + l_env])
        weights = [(w1[0], w2[0]) for w1, w2 in m._ffn_weights(pair)]
        sub = m.base(ao, eo, "a1", "e2", ffn_weights=weights)
        plain = m.base(ao, eo, "a1", "e2")
    assert torch.allclose(pred, sub, atol=1e-6)
    assert not torch.allclose(sub, plain, atol=1e-4)  # the masks do change the sub-policy


def test_batched_mixture_equals_naive_loop() -> None:
    m = modp(route_topk=0)
    random_masks(m)
    ao, eo = obs("a1", "e1", n=5)
    with torch.no_grad():
        batched = m(ao, eo, "a1", "e1")
        naive = m.forward_naive(ao, eo, "a1", "e1")
    assert torch.allclose(batched, naive, atol=1e-6)
    # and the training loss (multi-cell, one batched trunk call) equals the naive implementation's
    batches = dataset().sample(9, torch.Generator().manual_seed(0))
    nv = MoDPPolicy.from_base(m.base, {**SMALL, "route_topk": 0, "route_impl": "naive"})
    nv.load_state_dict(m.state_dict())
    with torch.no_grad():
        assert float(m.compute_loss(batches)[0]) == pytest.approx(float(nv.compute_loss(batches)[0]), rel=1e-5)


def test_topk_with_all_pairs_equals_exact_including_gradients() -> None:
    exact = modp(route_topk=0)
    random_masks(exact)
    full = MoDPPolicy.from_base(exact.base, {**SMALL, "route_topk": exact.cfg.num_pairs})
    full.load_state_dict(exact.state_dict())
    batches = dataset().sample(9, torch.Generator().manual_seed(0))
    losses = []
    for m in (exact, full):
        m.train()
        loss, logs = m.compute_loss(batches)
        loss.backward()
        losses.append(float(loss.detach()))
    assert losses[0] == pytest.approx(losses[1], rel=1e-5)
    assert logs["route_mass"] == pytest.approx(1.0)
    w_e, w_f = exact.base.trunk.blocks[0].fc1.weight.grad, full.base.trunk.blocks[0].fc1.weight.grad
    assert torch.allclose(w_e, w_f, atol=1e-6, rtol=1e-4)
    assert torch.allclose(exact.gacc_0_fc2, full.gacc_0_fc2, atol=1e-6, rtol=1e-4)  # Eq. 12 window
    assert torch.allclose(exact.gacc_mass, full.gacc_mass, atol=1e-5)
    assert torch.allclose(exact.aepd.P_agent.grad, full.aepd.P_agent.grad, atol=1e-6, rtol=1e-4)


def test_topk_routing_renormalises_and_reports_mass() -> None:
    w = torch.tensor([[0.5, 0.3, 0.15, 0.05]])
    idx, kept, mass = R.topk_pairs(w, 2)
    assert idx.tolist() == [[0, 1]] and torch.allclose(kept, torch.tensor([[0.625, 0.375]]))
    assert float(mass) == pytest.approx(0.8)
    wa, we = torch.softmax(torch.randn(3, 4), -1), torch.softmax(torch.randn(3, 5), -1)
    wp = R.pair_weights(wa, we)
    assert wp.shape == (3, 20) and torch.allclose(wp.sum(-1), torch.ones(3))
    assert torch.allclose(wp[:, 2 * 5 + 3], wa[:, 2] * we[:, 3])


# -- training, variants, checkpoints -------------------------------------------------------------------------
@pytest.mark.parametrize(
    "over",
    [{}, {"route_topk": 0}, {"aepd_loss": False}, {"policy_prototypes": False}, {"agent_env_prototypes": False}],
    ids=["default", "exact", "no-aepd-loss", "no-policy-prototypes", "no-agent-env-prototypes"],
)
def test_tiny_training_loop_decreases_the_loss(over: dict) -> None:
    m = modp(mask_update_every=5, **over)
    ds = dataset()
    m.prepare(ds)
    opt = torch.optim.AdamW(m.parameters(), lr=1e-2)
    g = torch.Generator().manual_seed(0)
    fixed = ds.sample(30, torch.Generator().manual_seed(9))
    m.eval()
    with torch.no_grad():
        start = float(m.compute_loss(fixed)[1]["action_loss"])
    m.train()
    for step in range(1, 41):
        loss, logs = m.compute_loss(ds.sample(12, g))
        opt.zero_grad()
        loss.backward()
        opt.step()
        m.after_step(step)
    m.eval()
    with torch.no_grad():
        end = float(m.compute_loss(fixed)[1]["action_loss"])
    assert end < 0.85 * start, (start, end)  # ≈ 0.78 for every variant
    assert ("aepd_loss" in logs) == m.cfg.aepd_loss


def test_no_policy_prototypes_starts_at_base() -> None:
    m = modp(policy_prototypes=False)
    assert not m._matrices and not any(k.startswith("mask_") for k in m.state_dict())
    ao, eo = obs("a2", "e1")
    with torch.no_grad():
        assert torch.allclose(m(ao, eo, "a2", "e1"), m.base(ao, eo, "a2", "e1"), atol=1e-6)


def test_checkpoint_round_trip_keeps_masks_and_state() -> None:
    m = modp(mask_update_every=3)
    ds = dataset()
    m.prepare(ds)
    opt = torch.optim.AdamW(m.parameters(), lr=1e-3)
    g = torch.Generator().manual_seed(0)
    for step in range(1, 5):  # one mask update at step 3, a partial window after it
        loss, _ = m.compute_loss(ds.sample(12, g))
        opt.zero_grad()
        loss.backward()
        opt.step()
        m.after_step(step)
    state = m.state_dict()
    assert state["mask_0_fc1"].dtype == torch.bool and "soft_0_fc1" in state and "cell_x_mean" in state
    buf = io.BytesIO()
    torch.save(state, buf)
    buf.seek(0)
    loaded = torch.load(buf, weights_only=True)
    fresh = MoDPPolicy.from_base(base_policy(seed=5), {**SMALL, "mask_update_every": 3})
    assert not torch.equal(fresh.mask_0_fc1, m.mask_0_fc1)
    fresh.load_state_dict(loaded)
    for k, v in m.state_dict().items():
        assert torch.equal(v, fresh.state_dict()[k]), k
    m.eval()
    fresh.eval()
    ao, eo = obs("a2", "e2")
    with torch.no_grad():
        assert torch.equal(m(ao, eo, "a2", "e2"), fresh(ao, eo, "a2", "e2"))
    assert fresh.mask_keep_fraction() == pytest.approx(m.mask_keep_fraction())


def test_resume_through_the_training_loop_is_exact(tmp_path) -> None:
    """train.py: a run interrupted after a checkpoint and resumed ends exactly where an uninterrupted run does."""
    from modp_bench.train import TrainConfig, train

    cfg = TrainConfig(steps=6, batch_size=9, warmup_steps=1, log_every=1, val_every=100, ckpt_every=2)
    over = {**SMALL, "mask_update_every": 3}

    def run(run_dir, crash_at: int | None = None) -> MoDPPolicy:
        torch.manual_seed(0)
        policy = MoDPPolicy.from_base(base_policy(), over)
        if crash_at:
            original = policy.after_step

            def crashing(step: int) -> None:
                original(step)
                if step == crash_at:
                    raise KeyboardInterrupt

            policy.after_step = crashing  # type: ignore[method-assign]
        train(policy, dataset(), cfg, run_dir, progress=False)
        return policy

    straight = run(tmp_path / "a")
    with pytest.raises(KeyboardInterrupt):
        run(tmp_path / "b", crash_at=5)  # checkpoint at step 4, crash mid-window
    resumed = run(tmp_path / "b")
    for k, v in straight.state_dict().items():
        assert torch.equal(v, resumed.state_dict()[k]), k


def test_config_validation_and_full_config() -> None:
    with pytest.raises(BenchError, match="modp.num_protos"):
        MoDPConfig.from_dict({"num_protos": 4}, "baselines/modp.yaml")
    with pytest.raises(BenchError, match="modp.route_topk"):
        MoDPConfig.from_dict({"route_topk": 37})
    with pytest.raises(BenchError, match="modp.sparsity"):
        MoDPConfig.from_dict({"sparsity": "l0"})
    with pytest.raises(BenchError, match="modp.gamma"):
        MoDPConfig.from_dict({"gamma": "high"})
    for key, text in (("num_prototypes", "4"), ("aepd_loss", "false"), ("gamma", "0.1")):  # no string coercion
        with pytest.raises(BenchError, match=f"modp.{key}: expected"):
            MoDPConfig.from_dict({key: text})
    with pytest.raises(BenchError, match="modp.lambda_o: must be a finite number"):
        MoDPConfig.from_dict({"lambda_o": float("nan")})
    assert MoDPConfig.from_dict({"num_prototypes": 4, "aepd_loss": False}).num_pairs == 16
    # run.py passes the whole resolved method config: its modp section is used, errors name the file
    m = MoDPPolicy.from_base(base_policy(), {"method": "modp", "policy": "modp", "modp": SMALL})
    assert m.cfg.num_prototypes == 3
    with pytest.raises(BenchError, match="baselines/modp-x.yaml: modp.bad"):
        MoDPPolicy.from_base(base_policy(), {"method": "modp-x", "policy": "modp", "modp": {"bad": 1}})


def test_method_files_resolve_to_valid_configs() -> None:
    from modp_bench.methods import resolve_method

    expect = {
        "modp": {},
        "modp-no-aepd-loss": {"aepd_loss": False},
        "modp-no-policy-prototypes": {"policy_prototypes": False},
        "modp-no-agent-env-prototypes": {"agent_env_prototypes": False},
    }
    for name, flags in expect.items():
        cfg, _ = resolve_method(name, "quick", overrides={"modp.num_prototypes": "4", "modp.gamma": "0.1"})
        assert cfg["policy"] == "modp" and cfg.get("base_method") == "hpt"
        mc = MoDPConfig.from_dict(cfg["modp"], name)
        assert mc.num_prototypes == 4 and mc.gamma == 0.1
        for k, v in {"aepd_loss": True, "policy_prototypes": True, "agent_env_prototypes": True, **flags}.items():
            assert getattr(mc, k) == v, (name, k)
    # every MoDPConfig field is in baselines/modp.yaml, so every one can be --set
    cfg, _ = resolve_method("modp", "quick")
    assert set(cfg["modp"]) == set(MoDPConfig().to_dict())


# -- diagnostics --------------------------------------------------------------------------------------------
def test_diagnostics_scores_and_heatmap(tmp_path) -> None:
    agents = ["a1"] * 4 + ["a2"] * 4
    assert nmi(agents, np.array([0] * 4 + [1] * 4)) == pytest.approx(1.0)
    assert nmi(agents, np.array([0, 1] * 4)) == pytest.approx(0.0, abs=1e-9)
    assert purity(agents, np.array([0] * 8)) == pytest.approx(0.5)
    wa = np.eye(3)[[0] * 4 + [2] * 4]
    we = np.eye(3)[[1, 0] * 4]
    envs = ["e1", "e2"] * 4
    d = prototype_diagnostics(wa, we, agents, envs)
    assert d["agent_purity"]["nmi"] == pytest.approx(1.0) and d["env_purity"]["purity"] == pytest.approx(1.0)
    assert d["leakage"]["agent_prototypes_vs_env_nmi"] == pytest.approx(0.0, abs=1e-6)
    assert d["agent_weights"]["a2"] == [0.0, 0.0, 1.0]
    png = write_heatmap(d, tmp_path / "h.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_policy_diagnostics_method() -> None:
    m = modp()
    m.prepare(dataset())
    batches = [(a, e, *obs(a, e, n=6, seed=i)) for i, (a, e) in enumerate([*TRAIN_CELLS, ("a2", "e2")])]
    d = m.diagnostics(batches)
    assert d["samples"] == 24 and set(d["agent_weights"]) == {"a1", "a2"} and set(d["env_weights"]) == {"e1", "e2"}
    assert all(len(v) == 3 and sum(v) == pytest.approx(1.0, abs=1e-4) for v in d["agent_weights"].values())
    assert 0 < d["route_mass_mean"] <= 1 and 0 < d["mask_keep"] <= 1
    import json

    json.dumps(d)  # JSON-able


# -- end to end through the CLI (simulator) -----------------------------------------------------------------
E2E_TINY = [
    *TINY_TRAIN,
    "--set", "modp.num_prototypes=2",
    "--set", "modp.aepd_warmup_steps=5",
    "--set", "modp.sensitivity_batches=1",
    "--set", "modp.prepare_batch_size=12",
    "--set", "modp.mask_update_every=2",
]  # fmt: skip


@pytest.mark.sim
@pytest.mark.slow
def test_tiny_end_to_end_modp_run_and_resume(tiny, tmp_path) -> None:
    """`run --method modp` on a 2x2 sub-grid: trains its HPT base first, then MoDP; killed and resumed = same."""
    import json
    import shutil
    import signal

    import yaml

    out_a, out_b = tmp_path / "runs_a", tmp_path / "runs_b"
    collect_tiny(tiny, "a4:e4,a4:e5,a5:e4")

    def args(out) -> list[str]:
        return [*run_args(tiny, "modp", out=out), *E2E_TINY]

    a = run_cli(*args(out_a))
    assert a.returncode == 0, a.stderr[-3000:]
    runs = out_a / "canonical" / "cross-domain"
    assert (runs / "hpt" / "seed0" / "metrics.json").exists()  # π_base was trained first
    m = json.loads((runs / "modp" / "seed0" / "metrics.json").read_text())
    assert m["complete"] is True and m["method"] == "modp" and list(m["cells"]) == ["a5:e5"]
    cfg = yaml.safe_load((runs / "modp" / "seed0" / "config.yaml").read_text())
    assert cfg["modp"]["num_prototypes"] == 2 and cfg["modp"]["mask_update_every"] == 2
    log = (runs / "modp" / "seed0" / "train_log.csv").read_text().splitlines()
    assert {"aepd_loss", "route_mass", "mask_keep"} <= set(log[0].split(","))
    diag = m["diagnostics"]  # prototype weights over the evaluation inputs, and their heatmap
    assert diag["cells"] == ["a5:e5"] and list(diag["agent_weights"]) == ["a5"] and diag["samples"] > 0
    assert abs(sum(diag["agent_weights"]["a5"]) - 1.0) < 1e-4 and len(diag["env_weights"]["e5"]) == 2
    assert (runs / "modp" / "seed0" / "prototypes.png").stat().st_size > 1000

    # killed after step 5 (last checkpoint: step 3, mid Eq.-12 window), rerun: the same metrics
    shutil.copytree(runs / "hpt", out_b / "canonical" / "cross-domain" / "hpt")
    killed = run_cli(*args(out_b), die_at=5)
    assert killed.returncode == -signal.SIGKILL
    resumed = run_cli(*args(out_b))
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert "resumed from step 3" in resumed.stdout
    mb = json.loads((out_b / "canonical" / "cross-domain" / "modp" / "seed0" / "metrics.json").read_text())
    assert stable(mb) == stable(m)
