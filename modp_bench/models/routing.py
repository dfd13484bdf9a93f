"""DPR: Disentangled Prototype Routing (MoDP paper §4.3, Eq. 10) — exact, top-k and naive mixtures.

Eq. 10 mixes the P = K_α·K_ε policy prototypes π_kl with weights ``w_α^k w_ε^l``. Three implementations of the
trunk part (stems and heads are the caller's):

* :func:`trunk_exact` — all P masked trunks in **one** batched call through the trunk's leading-dimension FFN
  override (``tokens [P, N, T, d]``, weights ``[P, out, in]``);
* :func:`trunk_grouped` — top-k routing: every (sample, slot) row runs only its pair's trunk; rows are sorted by
  pair so that each block's attention runs once over all rows and its FFN once per used pair on a contiguous
  slice (MoE-style dispatch; no per-(sample, slot) weight copies);
* the naive loop of P separate forwards, kept for tests and ``modp-bench bench modp``
  (:meth:`modp_bench.models.modp.MoDPPolicy.forward_naive`).
"""

from __future__ import annotations

from collections.abc import Callable

import torch
import torch.nn.functional as F

from .trunk import Block, FFNWeights, Trunk


def pair_weights(w_agent: torch.Tensor, w_env: torch.Tensor) -> torch.Tensor:
    """Eq. 10's mixture weights ``w_α^k w_ε^l`` for every pair, flattened ``[N, K_α·K_ε]`` (p = k·K_ε + l).

    They sum to 1 per sample (product of two distributions).
    """
    return (w_agent.unsqueeze(-1) * w_env.unsqueeze(-2)).flatten(-2)


def topk_pairs(weights: torch.Tensor, k: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Keep the k heaviest pairs of each sample and renormalise over them (Eq. 10 restricted to the top k).

    Returns ``(idx [N, k], renormalised weights [N, k], mass [N])`` where mass is the share of the full
    mixture the kept pairs cover (1 when k = P). The renormalised weights stay differentiable in ``weights``.
    """
    top, idx = torch.topk(weights, k, dim=-1)
    mass = top.sum(-1)
    return idx, top / mass.clamp_min(1e-12).unsqueeze(-1), mass


def mix(preds: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """Eq. 10: ``â = Σ_p w_p π_p(x)``; ``preds [N, S, H, A]`` (S sub-policies per sample), ``weights [N, S]``."""
    return torch.einsum("ns,nsha->nha", weights, preds)


#: Most (pair, sample) rows one batched exact call holds; larger batches (validation) run in row chunks.
EXACT_MAX_ROWS = 4096


def trunk_exact(
    trunk: Trunk, tokens: torch.Tensor, ffn_weights: list[FFNWeights], max_rows: int = EXACT_MAX_ROWS
) -> torch.Tensor:
    """All P policy prototypes' trunks at once: ``tokens [N, T, d]``, weights ``[P, out, in]`` -> ``[N, P, d]``.

    One batched trunk call over ``[P, N, T, d]``; a batch with more than ``max_rows`` (pair, sample) rows is
    split into sample chunks to bound memory (same result).
    """
    n_pairs = ffn_weights[0][0].shape[0]
    chunk = max(1, max_rows // n_pairs)
    outs = [
        trunk(part.unsqueeze(0).expand(n_pairs, *part.shape), ffn_weights).transpose(0, 1)  # [n, P, d]
        for part in tokens.split(chunk)
    ]
    return outs[0] if len(outs) == 1 else torch.cat(outs)


def _ffn(block: Block, h: torch.Tensor, w1: torch.Tensor, w2: torch.Tensor) -> torch.Tensor:
    """``Block.ffn`` with 2-D override weights as plain ``linear`` calls (one matmul over all rows, where the
    broadcasting einsum of ``Block.ffn`` would run one small matmul per sample)."""
    return F.linear(block.dropout(F.gelu(F.linear(h, w1, block.fc1.bias))), w2, block.fc2.bias)


def trunk_grouped(
    trunk: Trunk,
    tokens: torch.Tensor,
    pair_idx: torch.Tensor,
    ffn_weights: Callable[[torch.Tensor], list[FFNWeights]],
) -> torch.Tensor:
    """Top-k routing: row (i, j) runs sample i through pair ``pair_idx[i, j]``'s trunk. ``-> [N, k, d]``.

    ``ffn_weights(used)`` returns, per block, the masked weights ``[U, out, in]`` of the used pairs ``used [U]``
    (sorted, unique). Equal to :func:`trunk_exact` gathered at ``pair_idx`` (tests/test_modp.py).
    """
    n, k = pair_idx.shape
    flat = pair_idx.reshape(-1)
    order = torch.argsort(flat, stable=True)
    used, counts = torch.unique_consecutive(flat[order], return_counts=True)
    sizes = counts.tolist()
    weights = ffn_weights(used)
    x = tokens[order // k]  # [R, T, d], rows grouped by pair
    for block, (w1, w2) in zip(trunk.blocks, weights, strict=True):
        h = block.ln1(x)
        a, _ = block.attn(h, h, h, need_weights=False)
        x = x + block.dropout(a)
        # split / unbind (not indexing): their backward concatenates / stacks the pieces' gradients instead of
        # zero-filling a full-size gradient per piece (which cost ~2/3 of a step).
        parts = zip(block.ln2(x).split(sizes), w1.unbind(0), w2.unbind(0), strict=True)
        ffn = torch.cat([_ffn(block, hu, a1, a2) for hu, a1, a2 in parts], dim=0)
        x = x + block.dropout(ffn)
    pooled = trunk.ln_f(x).mean(dim=-2)  # [R, d] in sorted order
    inverse = torch.empty_like(order)
    inverse[order] = torch.arange(order.numel(), device=order.device)
    return pooled[inverse].view(n, k, -1)
