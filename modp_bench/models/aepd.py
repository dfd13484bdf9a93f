"""AEPD: Agent and Environment Prototypes Disentanglement (MoDP paper §4.1, Eq. 2–7).

One function per equation; the module :class:`AEPD` holds the parameters (dual-head encoder f = [f_α, f_ε],
prototype matrices P_α ∈ R^{d_α×K_α}, P_ε ∈ R^{d_ε×K_ε}, linear decoder g). Every choice made where the paper is
ambiguous is listed in docs/method.md next to the equation number.

Shapes: ``x [N, d]`` interaction embeddings, ``z [N, d_p]``, ``P [d_p, K]``, ``w [N, K]``.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

SPARSITY_TERMS = ("entropy", "l1_as_printed")


# -- Eq. 2-3 ---------------------------------------------------------------------------------------------------
def prototype_weights(prototypes: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
    """Eq. 3: ``w = softmax(Pᵀ z)`` — attention of each feature over the K prototype columns. ``[N, K]``."""
    return torch.softmax(z @ prototypes, dim=-1)


def prototype_features(prototypes: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """Eq. 2: ``z̃ = P w`` — a convex combination of the prototype columns (w is a softmax). ``[N, d_p]``."""
    return w @ prototypes.T


# -- Eq. 4 -----------------------------------------------------------------------------------------------------
def reconstruction_loss(x_hat: torch.Tensor, x: torch.Tensor, scale: torch.Tensor | float = 1.0) -> torch.Tensor:
    """Eq. 4, first term: ``‖g(z̃_α ⊕ z̃_ε) − x_⟨α,ε⟩‖²``, as a mean over samples and dimensions, divided by ``scale``.

    The paper sums squared norms over samples; the mean only rescales the term. ``scale`` (the caller passes the
    mean per-dimension variance of x in the batch, detached) makes the term scale-free: 1 = no better than
    predicting the batch mean, whatever the magnitude of the stems' tokens — so λ's and the gradient clipping of
    the training loop mean the same thing on every dataset (docs/method.md, Eq. 4).
    """
    return F.mse_loss(x_hat, x) / scale


def compositional_pairs(
    agent_idx: torch.Tensor, env_idx: torch.Tensor, train_cells: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """The batch-cell pairs ``(c, c')`` Eq. 4's compositional term uses.

    ``agent_idx[c]``, ``env_idx[c]`` are the agent and env of batch cell c; ``train_cells [n_agents, n_envs]`` is
    True for training cells. A pair qualifies when ε_c ≠ ε_c' (Eq. 4's condition) **and** the recombined cell
    ⟨α_c, ε_c'⟩ is a training cell, since only a training cell has an embedding to reconstruct. Returns index
    tensors ``(I, J)`` into the batch cells.
    """
    c = agent_idx.shape[0]
    i, j = torch.meshgrid(torch.arange(c), torch.arange(c), indexing="ij")
    i, j = i.reshape(-1), j.reshape(-1)
    ok = (env_idx[i] != env_idx[j]) & train_cells[agent_idx[i], env_idx[j]]
    return i[ok], j[ok]


def compositional_loss(
    decoder: nn.Module,
    zt_agent: torch.Tensor,
    zt_env: torch.Tensor,
    agent_idx: torch.Tensor,
    env_idx: torch.Tensor,
    cell_targets: torch.Tensor,
    train_cells: torch.Tensor,
    scale: torch.Tensor | float = 1.0,
) -> torch.Tensor:
    """Eq. 4, second term: ``‖g(z̃_α ⊕ z̃_ε′) − x_⟨α,ε′⟩‖²`` over qualifying cell pairs (:func:`compositional_pairs`).

    ``zt_agent``, ``zt_env`` are ``[C, m, d_p]`` (m samples of each of the C batch cells); sample s of cell c is
    recombined with sample s of cell c'. The target ``x_⟨α,ε′⟩`` is ``cell_targets[α, ε′]``, the running mean
    embedding of that training cell (two different states cannot reconstruct one particular sample, so the
    cell's typical embedding is the target). Divided by ``scale`` as :func:`reconstruction_loss`. Zero (with a
    graph) when no pair qualifies.
    """
    i, j = compositional_pairs(agent_idx, env_idx, train_cells)
    if i.numel() == 0:
        return zt_agent.sum() * 0.0
    x_hat = decoder(torch.cat([zt_agent[i], zt_env[j]], dim=-1))  # [n_pairs, m, d]
    target = cell_targets[agent_idx[i], env_idx[j]].unsqueeze(1).expand_as(x_hat)
    return F.mse_loss(x_hat, target) / scale


def cr_loss(rec: torch.Tensor, comp: torch.Tensor, lambda_cr: float) -> torch.Tensor:
    """Eq. 4: ``L_CR = reconstruction + λ_CR · compositional``."""
    return rec + lambda_cr * comp


# -- Eq. 5 -----------------------------------------------------------------------------------------------------
def orthogonality_loss(zt_agent: torch.Tensor, zt_env: torch.Tensor) -> torch.Tensor:
    """Eq. 5: ``L_o = (z̃_αᵀ z̃_ε / (‖z̃_α‖ ‖z̃_ε‖))²``, mean over samples. Needs ``d_α = d_ε``."""
    if zt_agent.shape[-1] != zt_env.shape[-1]:
        raise ValueError("Eq. 5 needs d_α = d_ε (the dot product of agent and env features)")
    return F.cosine_similarity(zt_agent, zt_env, dim=-1, eps=1e-8).pow(2).mean()


# -- Eq. 6 -----------------------------------------------------------------------------------------------------
def sparsity_l1_as_printed(w_agent: torch.Tensor, w_env: torch.Tensor) -> torch.Tensor:
    """Eq. 6 exactly as printed: ``‖w_α‖₁ + ‖w_ε‖₁`` (mean over samples).

    w is a softmax, so each ℓ1 norm is identically 1: the term is the constant 2 and its gradient is zero
    (tests/test_modp.py proves it). Kept selectable (``sparsity: l1_as_printed``) to reproduce the paper literally.
    """
    return (w_agent.abs().sum(-1) + w_env.abs().sum(-1)).mean()


def sparsity_entropy(w_agent: torch.Tensor, w_env: torch.Tensor) -> torch.Tensor:
    """The shipped Simplicity term (replaces Eq. 6): ``H(w_α)/log K_α + H(w_ε)/log K_ε``, mean over samples.

    Entropy is minimal (0) exactly for a one-hot w, i.e. when a feature relies on a single prototype, which is
    what Eq. 6's prose asks for ("each feature should rely on only a small subset of prototypes"). Normalised by
    log K so that the term lies in [0, 2] whatever the prototype count (Fig. 6a sweeps K).
    """

    def h(w: torch.Tensor) -> torch.Tensor:
        ent = -(w * torch.log(w.clamp_min(1e-12))).sum(-1)
        return ent / math.log(w.shape[-1]) if w.shape[-1] > 1 else ent

    return (h(w_agent) + h(w_env)).mean()


def sparsity_loss(w_agent: torch.Tensor, w_env: torch.Tensor, kind: str) -> torch.Tensor:
    """Eq. 6 ``L_s`` of the selected kind (``entropy`` — the default — or ``l1_as_printed``)."""
    if kind == "entropy":
        return sparsity_entropy(w_agent, w_env)
    if kind == "l1_as_printed":
        return sparsity_l1_as_printed(w_agent, w_env)
    raise ValueError(f"unknown sparsity term {kind!r} (known: {', '.join(SPARSITY_TERMS)})")


# -- Eq. 7 -----------------------------------------------------------------------------------------------------
def aepd_loss(
    l_cr: torch.Tensor, l_o: torch.Tensor, l_s: torch.Tensor, lambda_o: float, lambda_s: float
) -> torch.Tensor:
    """Eq. 7: ``L_AEPD = L_CR + λ_o L_o + λ_s L_s``."""
    return l_cr + lambda_o * l_o + lambda_s * l_s


# -- module ----------------------------------------------------------------------------------------------------
def _mlp(d_in: int, hidden: int, d_out: int) -> nn.Sequential:
    """The encoder heads f_α, f_ε: two-layer MLPs with ReLU (§5.1)."""
    return nn.Sequential(nn.Linear(d_in, hidden), nn.ReLU(), nn.Linear(hidden, d_out))


class AEPD(nn.Module):
    """Dual-head encoder, prototype matrices and linear decoder (§4.1, §5.1: 6 prototypes of dim 64 each).

    With ``use_prototypes=False`` (ablation ``modp-no-agent-env-prototypes``) there are no prototype matrices:
    the decoder and Eq. 5 act on the raw heads z_α, z_ε, and there are no prototype weights.
    """

    def __init__(
        self,
        d_in: int,
        num_agent_prototypes: int = 6,
        num_env_prototypes: int = 6,
        proto_dim: int = 64,
        hidden: int = 256,
        use_prototypes: bool = True,
    ) -> None:
        super().__init__()
        self.use_prototypes = use_prototypes
        self.f_agent = _mlp(d_in, hidden, proto_dim)
        self.f_env = _mlp(d_in, hidden, proto_dim)
        if use_prototypes:
            # Unit-norm-ish columns: logits Pᵀz start at the scale of z, so w starts soft but not uniform.
            self.P_agent = nn.Parameter(torch.randn(proto_dim, num_agent_prototypes) / math.sqrt(proto_dim))
            self.P_env = nn.Parameter(torch.randn(proto_dim, num_env_prototypes) / math.sqrt(proto_dim))
        self.decoder = nn.Linear(2 * proto_dim, d_in)

    def encode(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        """``x [N, d]`` -> ``z_a, z_e`` (heads), ``w_a, w_e`` (Eq. 3) and ``zt_a, zt_e`` (Eq. 2).

        Without prototypes ``zt_* = z_*`` and there are no ``w_*``.
        """
        z_a, z_e = self.f_agent(x), self.f_env(x)
        out = {"z_a": z_a, "z_e": z_e}
        if self.use_prototypes:
            out["w_a"] = prototype_weights(self.P_agent, z_a)
            out["w_e"] = prototype_weights(self.P_env, z_e)
            out["zt_a"] = prototype_features(self.P_agent, out["w_a"])
            out["zt_e"] = prototype_features(self.P_env, out["w_e"])
        else:
            out["zt_a"], out["zt_e"] = z_a, z_e
        return out

    def decode(self, zt_agent: torch.Tensor, zt_env: torch.Tensor) -> torch.Tensor:
        """Alg. 1 line 10: ``x̂ = g(z̃_α ⊕ z̃_ε)``."""
        return self.decoder(torch.cat([zt_agent, zt_env], dim=-1))
