"""PPD: Policy Prototype Disentanglement (MoDP paper §4.2, Eq. 8–9) and the mask update of Eq. 12 (§4.3).

A policy prototype π_kl is π_base with every trunk FFN weight matrix W_ℓ (fc1 and fc2 of each block) replaced
by ``M_kl^(ℓ) ⊙ W_ℓ`` (Eq. 8). Masks are binary, obtained by thresholding a normalised connection sensitivity
(Eq. 9). Shapes: ``W [out, in]``; masks and sensitivities of all P = K_α·K_ε pairs ``[P, out, in]``; pair index
``p = k · K_ε + l``.
"""

from __future__ import annotations

import torch


def masked_weights(masks: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """Eq. 8: the sub-policy weights ``M_kl ⊙ W`` for every pair at once: ``[P, out, in]`` (masks may be bool)."""
    return weight * masks


def connection_sensitivity(weight: torch.Tensor, grad: torch.Tensor) -> torch.Tensor:
    """Eq. 9: ``S = |W ⊙ ∂L/∂W|`` (``grad`` may carry a leading pair dimension)."""
    return (weight * grad).abs()


def normalise_sensitivity(sens: torch.Tensor) -> torch.Tensor:
    """Divide each pair's sensitivity map of one weight matrix by its maximum, so values lie in [0, 1].

    This is the normalisation that gives Eq. 9's threshold γ a meaning independent of the loss scale, the layer
    and the pair's share of the data: γ = 0.05 keeps the connections whose sensitivity is above 5% of the most
    sensitive connection of that matrix for that pair. A map that is identically zero stays zero.
    """
    peak = sens.flatten(1).amax(dim=1).clamp_min(torch.finfo(sens.dtype).tiny)
    return sens / peak.view(-1, *([1] * (sens.dim() - 1)))


def threshold_masks(norm_sens: torch.Tensor, gamma: float) -> torch.Tensor:
    """Eq. 9: ``M = 𝕀(S > γ)`` on the normalised sensitivity; a bool tensor of the same shape."""
    return norm_sens > gamma


def momentum_update(
    soft_mask: torch.Tensor, norm_sens: torch.Tensor, momentum: float, relevance: torch.Tensor | None = None
) -> torch.Tensor:
    """Eq. 12 (reading that keeps M in [0, 1]): ``M̄ ← M̄ + (1 − λ) r (Ŝ − M̄)``, per pair.

    Eq. 12 as printed, ``M ← λ M + (1 − λ) w_α w_ε ∇_M L_P``, adds a signed gradient to a mask and leaves [0, 1]
    after one step. Here the quantity averaged is the normalised sensitivity ``Ŝ = |W ⊙ ∇_{M⊙W} L_P| / max`` — the
    magnitude of ``∇_M L_P`` itself, since ``∂L/∂M = W ⊙ ∂L/∂(M⊙W)`` — and the factor ``w_α^k w_ε^l`` of Eq. 12
    becomes the per-pair rate ``r ∈ [0, 1]`` (``relevance [P]``: the pair's routing mass relative to the most used
    pair; None = 1 for every pair, the plain EMA ``M̄ ← λ M̄ + (1 − λ) Ŝ``). With r = 0 a pair keeps its value.
    ``M̄`` stays a convex combination of maps in [0, 1], so it stays in [0, 1]; :func:`threshold_masks` turns it
    into the binary mask the sub-policy uses. Updates ``soft_mask`` in place and returns it.
    """
    if relevance is None:
        return soft_mask.mul_(momentum).add_(norm_sens, alpha=1.0 - momentum)
    rate = ((1.0 - momentum) * relevance.clamp(0.0, 1.0)).view(-1, *([1] * (soft_mask.dim() - 1)))
    return soft_mask.add_(rate * (norm_sens - soft_mask))


def per_sample_linear_grads(inputs: torch.Tensor, grad_outputs: torch.Tensor) -> torch.Tensor:
    """Per-sample weight gradients of a Linear layer: ``G_i = Σ_t δ_{i,t} h_{i,t}ᵀ``, ``[N, out, in]``.

    ``inputs [N, T, in]`` (the layer's input), ``grad_outputs [N, T, out]`` (gradient at its output). Each
    sample's loss depends only on its own forward path (attention and LayerNorm act within a sample), so the
    gradient of any sample-weighted loss ``Σ_i c_i ℓ_i`` is ``Σ_i c_i G_i``: Eq. 9 for every pair from one
    backward pass (:meth:`modp_bench.models.modp.MoDPPolicy.prepare`).
    """
    return torch.einsum("nto,nti->noi", grad_outputs, inputs)
