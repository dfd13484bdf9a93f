"""MoDP's loss terms and update rules (docs/method.md) against values worked out by hand on tiny tensors, not
recomputed with the implementation's own functions: Eq. 4's reconstruction and compositional terms divided by
the variance of x, Eq. 7's weights, Eq. 11's ``mse`` option, the total L_P + λ_AEPD · L_AEPD, Alg. 1 line 15's
prototype momentum, and that training MoDP leaves π_base bit for bit as it was. Quick: no simulator."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
import torch
from helpers import Ep

from modp_bench.data.dataset import ChunkDataset
from modp_bench.models.hpt import HPTPolicy, ModelConfig
from modp_bench.models.modp import MoDPPolicy

AGENTS = {"a1": (3, 2), "a2": (4, 2)}  # obs dim, action dim
ENVS = {"e1": 2, "e2": 3}
TRAIN_CELLS = [("a1", "e1"), ("a1", "e2"), ("a2", "e1")]
#: d_model = 4: the interaction embedding x has 4 entries.
TINY = ModelConfig(
    d_model=4, n_blocks=1, n_heads=2, n_latents=1, n_input_tokens=1, stem_hidden=8, head_hidden=8, horizon=2
)
#: K_α = K_ε = 2 prototypes of dimension 2.
SMALL = {
    "num_prototypes": 2,
    "proto_dim": 2,
    "encoder_hidden": 4,
    "aepd_warmup_steps": 2,
    "prepare_batch_size": 6,
    "sensitivity_batches": 1,
}


def dataset() -> ChunkDataset:
    rng = np.random.default_rng(0)
    eps = {}
    for a, e in TRAIN_CELLS:
        (da, na), de = AGENTS[a], ENVS[e]
        w = rng.normal(size=(da + de, na))
        cell = []
        for i in range(2):
            ao, eo = rng.normal(size=(6, da)), rng.normal(size=(6, de))
            cell.append(Ep(ao, eo, np.tanh(np.concatenate([ao, eo], 1) @ w), seed=i))
        eps[(a, e)] = cell
    return ChunkDataset(eps, horizon=TINY.horizon, val_episodes=0)


def base_policy() -> HPTPolicy:
    torch.manual_seed(0)
    return HPTPolicy(TINY, {a: d for a, (d, _) in AGENTS.items()}, ENVS, {a: n for a, (_, n) in AGENTS.items()})


def modp(**over) -> MoDPPolicy:
    torch.manual_seed(1)
    return MoDPPolicy.from_base(base_policy(), {**SMALL, **over})


def t(rows) -> torch.Tensor:
    return torch.tensor(rows, dtype=torch.float32)


#: Two samples of x (d = 4). Per-dimension variances over the samples (not unbiased): 1, 0, 1, 4 -> mean 1.5.
X = t([[1, 2, 0, 4], [3, 2, 2, 0]])
X_MEAN = t([2, 2, 1, 2])
X_VAR = 1.5
#: Prototype features and weights of the two samples, chosen for round Eq. 5 and Eq. 6 values:
#: cos²(z̃_α, z̃_ε) = 0 and 1 -> L_o = 0.5; normalised entropies (0 + 1) and (1 + 1) -> L_s = 1.5.
ENC = {
    "zt_a": t([[1, 0], [1, 1]]),
    "zt_e": t([[0, 1], [1, 1]]),
    "w_a": t([[1, 0], [0.5, 0.5]]),
    "w_e": t([[0.5, 0.5], [0.5, 0.5]]),
}


def constant_decoder(m: MoDPPolicy, bias: torch.Tensor) -> None:
    """g(·) = bias for every input: the reconstruction of every sample is ``bias``."""
    with torch.no_grad():
        m.aepd.decoder.weight.zero_()
        m.aepd.decoder.bias.copy_(bias)


# -- Eq. 4 and Eq. 7 ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("scale", [1.0, 10.0])
def test_eq4_reconstruction_is_the_mse_divided_by_the_variance_of_x(scale: float) -> None:
    """Predicting the batch mean scores exactly 1 whatever the scale of x; predicting 0 scores mean(x²) / var."""
    m = modp()
    one_cell = [(0, 2, "a1", "e1")]  # one batch cell: no compositional pair
    constant_decoder(m, scale * X_MEAN)
    _, logs = m._aepd_losses(scale * X, ENC, one_cell)
    assert logs["l_rec"] == pytest.approx(1.0, rel=1e-6)
    assert logs["l_comp"] == 0.0
    constant_decoder(m, torch.zeros(4))
    _, logs = m._aepd_losses(scale * X, ENC, one_cell)
    # (1 + 4 + 0 + 16 + 9 + 4 + 4 + 0) / 8 = 4.75 squared error per entry, over the mean variance 1.5
    assert logs["l_rec"] == pytest.approx(4.75 / X_VAR, rel=1e-6)


@pytest.mark.parametrize("lambda_cr", [1.0, 0.5])
def test_eq4_compositional_term_and_its_weight(lambda_cr: float) -> None:
    """Cells (a1, e1) and (a1, e2), one sample each: each recombination targets the other training cell's mean
    embedding; the term is divided by the batch variance of x as the reconstruction is."""
    m = modp(lambda_cr=lambda_cr)
    with torch.no_grad():
        m.cell_x_count[0, 0] = m.cell_x_count[0, 1] = 1  # (a1, e1), (a1, e2) are training cells
        m.cell_x_mean[0, 0] = X_MEAN  # the decoder's output: no error
        m.cell_x_mean[0, 1] = t([0, 0, 1, 2])  # error (2, 2, 0, 0): squared 8 over 4 entries
    constant_decoder(m, X_MEAN)
    _, logs = m._aepd_losses(X, ENC, [(0, 1, "a1", "e1"), (1, 2, "a1", "e2")])
    # reconstruction: the error of predicting the mean of each dimension over both samples, (1+1+0+0+1+1+4+4)/8
    assert logs["l_rec"] == pytest.approx(1.5 / X_VAR, rel=1e-6)
    comp = (0 + 8) / 8 / X_VAR  # two pairs x four entries
    assert logs["l_comp"] == pytest.approx(comp, rel=1e-6)
    l_cr = 1.5 / X_VAR + lambda_cr * comp
    assert logs["aepd_loss"] == pytest.approx(l_cr + 0.1 * 0.5 + 0.01 * 1.5, rel=1e-6)


@pytest.mark.parametrize(("lambda_o", "lambda_s"), [(0.1, 0.01), (0.3, 0.2), (0.0, 0.0)])
def test_eq7_weights_of_orthogonality_and_simplicity(lambda_o: float, lambda_s: float) -> None:
    m = modp(lambda_o=lambda_o, lambda_s=lambda_s)
    constant_decoder(m, X_MEAN)
    total, logs = m._aepd_losses(X, ENC, [(0, 2, "a1", "e1")])
    assert logs["l_o"] == pytest.approx(0.5, abs=1e-6)
    assert logs["l_s"] == pytest.approx(1.5, abs=1e-6)
    assert float(total.detach()) == pytest.approx(1.0 + lambda_o * 0.5 + lambda_s * 1.5, rel=1e-6)
    assert logs["aepd_loss"] == pytest.approx(float(total.detach()))


# -- Eq. 11 and the total loss -------------------------------------------------------------------------------------
def test_eq11_mse_option_by_hand() -> None:
    """Squared error per valid chunk step, averaged over the action entries and over the valid steps."""
    m = modp(imitation_loss="mse")
    pred = t([[[1, 2], [3, 4]], [[0, 0], [2, 0]]])  # [B=2, H=2, A=2]
    target = torch.zeros(2, 2, 2)
    # per step: (1+4)/2 = 2.5, (9+16)/2 = 12.5; (0+0)/2 = 0, (4+0)/2 = 2
    valid = torch.tensor([[True, False], [True, True]])
    assert float(m.imitation_loss(pred, target, valid)) == pytest.approx((2.5 + 0 + 2) / 3)
    assert float(m.imitation_loss(pred, target, torch.ones(2, 2, dtype=torch.bool))) == pytest.approx(17 / 4)
    assert float(m.imitation_loss(pred[:1], target[:1], valid[:1])) == pytest.approx(2.5)
    # the shipped default is HPT's smooth-L1 (β = 0.05): |d| - β/2 where |d| ≥ β
    default = modp()
    assert float(default.imitation_loss(pred[:1], target[:1], valid[:1])) == pytest.approx((0.975 + 1.975) / 2)


@pytest.mark.parametrize("lambda_aepd", [0.5, 3.0])
@pytest.mark.parametrize("imitation", ["mse", "smooth_l1"])
def test_total_loss_is_imitation_plus_weighted_aepd(lambda_aepd: float, imitation: str) -> None:
    """Alg. 1 lines 11-14: L = L_P + λ_AEPD · L_AEPD, L_P (Eq. 11) the mean over batch cells of each cell's loss
    over its valid chunk steps, recomputed here from the policy's own predictions."""
    m = modp(lambda_aepd=lambda_aepd, imitation_loss=imitation)
    ds = dataset()
    m.prepare(ds)
    batches = ds.sample(6, torch.Generator().manual_seed(0))
    assert any(not bool(b["valid"].all()) for b in batches)  # some chunk steps lie past an episode's end
    with torch.no_grad():  # no running-mean update, so both computations see the same state
        loss, logs = m.compute_loss(batches)
        per_cell = []
        for b in batches:
            d = m(b["agent_obs"], b["env_obs"], b["agent"], b["env"]) - b["actions"]
            if imitation == "mse":
                per_step = (d**2).mean(-1)
            else:
                beta = TINY.smooth_l1_beta
                per_step = torch.where(d.abs() < beta, 0.5 * d**2 / beta, d.abs() - 0.5 * beta).mean(-1)
            per_cell.append(float(per_step[b["valid"]].sum()) / int(b["valid"].sum()))
    l_p = sum(per_cell) / len(per_cell)
    assert logs["action_loss"] == pytest.approx(l_p, rel=1e-5)
    assert logs["loss"] == pytest.approx(l_p + lambda_aepd * logs["aepd_loss"], rel=1e-5)
    assert float(loss) == pytest.approx(logs["loss"], rel=1e-6)


# -- Alg. 1 line 15: prototype momentum ----------------------------------------------------------------------------
def test_proto_momentum_is_a_damped_step() -> None:
    """``P ← μ P_prev + (1 − μ) P`` after each optimiser step: with SGD (lr 1) and gradient G that is
    ``P_prev − (1 − μ) G``; the next step starts from there."""
    mu = 0.75
    m = modp(proto_momentum=mu)
    p0 = t([[1, 2], [3, 4]])
    with torch.no_grad():
        for p, prev in ((m.aepd.P_agent, m.proto_prev_agent), (m.aepd.P_env, m.proto_prev_env)):
            p.copy_(p0)
            prev.copy_(p0)
    opt = torch.optim.SGD([m.aepd.P_agent, m.aepd.P_env], lr=1.0)
    g1, g2 = t([[4, 4], [4, 4]]), t([[-8, 0], [4, 0]])
    # P_agent's gradient is g, P_env's 2 g. Step 1 from p0, step 2 from step 1's result:
    #   agent: p0 - g1/4 = [[0, 1], [2, 3]];  then - g2/4 = [[2, 1], [1, 3]]
    #   env:   p0 - g1/2 = [[-1, 0], [1, 2]]; then - g2/2 = [[3, 0], [-1, 2]]
    hand = {1: (t([[0, 1], [2, 3]]), t([[-1, 0], [1, 2]])), 2: (t([[2, 1], [1, 3]]), t([[3, 0], [-1, 2]]))}
    for step, g in ((1, g1), (2, g2)):
        m.aepd.P_agent.grad, m.aepd.P_env.grad = g.clone(), 2 * g
        opt.step()
        m.after_step(step)
        agent, env = hand[step]
        assert torch.allclose(m.aepd.P_agent.detach(), agent) and torch.allclose(m.aepd.P_env.detach(), env)
        assert torch.equal(m.proto_prev_agent, m.aepd.P_agent.detach())  # the next step's P_prev
        assert torch.equal(m.proto_prev_env, m.aepd.P_env.detach())


def test_proto_momentum_does_not_undo_the_aepd_warm_up() -> None:
    """prepare() trains P_α, P_ε (AEPD warm-up) before the first optimiser step; a step that does not move them
    must leave them where the warm-up put them."""
    m = modp(proto_momentum=0.9, aepd_warmup_steps=5)
    built = m.aepd.P_agent.detach().clone()
    m.prepare(dataset())
    warm = m.aepd.P_agent.detach().clone()
    assert not torch.allclose(warm, built)  # the warm-up moved the prototypes
    m.after_step(1)  # an optimiser step that left P unchanged
    assert torch.allclose(m.aepd.P_agent.detach(), warm)


# -- π_base stays untouched ----------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "over",
    [{"mask_update_every": 2, "proto_momentum": 0.5}, {"route_topk": 0}, {"policy_prototypes": False}],
    ids=["default-with-momentum", "exact", "no-policy-prototypes"],
)
def test_training_modp_leaves_pi_base_bit_identical(over: dict) -> None:
    """MoDP trains a copy of π_base (docs/method.md, "π_base"): prepare (AEPD warm-up, Eq. 9 masks), optimiser
    steps and Eq. 12 updates change the copy and leave every tensor of π_base, parameters and buffers, as it was."""
    base = base_policy()
    before = copy.deepcopy(base.state_dict())
    m = MoDPPolicy.from_base(base, {**SMALL, **over})
    ds = dataset()
    m.prepare(ds)
    opt = torch.optim.AdamW(m.parameters(), lr=1e-2)
    g = torch.Generator().manual_seed(0)
    for step in range(1, 5):
        loss, _ = m.compute_loss(ds.sample(6, g))
        opt.zero_grad()
        loss.backward()
        opt.step()
        m.after_step(step)
    after = base.state_dict()
    assert after.keys() == before.keys()
    for key, value in before.items():
        assert torch.equal(after[key], value), key
    assert all(p.grad is None for p in base.parameters())
    trained = m.base.state_dict()  # the copy MoDP trains did move
    assert any(not torch.equal(trained[k], v) for k, v in before.items())
    assert not math.isnan(float(loss.detach()))
