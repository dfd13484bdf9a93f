"""HPT-style stems: a per-key MLP followed by cross-attention onto learnable latent tokens.

HPT (Wang et al., NeurIPS 2024) keys stems by ``{domain}_{modality}``. modp-bench keys them by **agent**
(proprioception part of the state) and by **environment** (task-specific part). Keying by cell would give an
unseen cell no stem at all; keying by agent and env is what lets a held-out pair run (docs/method.md).
"""

from __future__ import annotations

import torch
from torch import nn


class CrossAttentionStem(nn.Module):
    """MLP -> ``n_input_tokens`` context tokens -> cross-attention from ``n_latents`` learnable queries.

    A state vector is one observation, so the MLP's output is split into a few context tokens; with a single
    context token cross-attention would give every latent the same value (docs/method.md, "Stems").
    """

    def __init__(
        self,
        in_dim: int,
        d_model: int,
        n_latents: int = 16,
        n_input_tokens: int = 4,
        hidden: int = 256,
        n_heads: int = 4,
    ) -> None:
        super().__init__()
        self.in_dim = in_dim
        self.n_input_tokens = n_input_tokens
        self.d_model = d_model
        self.mlp = nn.Sequential(
            nn.Linear(in_dim, hidden),
            nn.SiLU(),
            nn.Linear(hidden, n_input_tokens * d_model),
        )
        self.latents = nn.Parameter(torch.randn(n_latents, d_model) * 0.02)
        self.norm = nn.LayerNorm(d_model)
        self.attn = nn.MultiheadAttention(d_model, n_heads, batch_first=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``x [B, in_dim] -> tokens [B, n_latents, d_model]``."""
        ctx = self.norm(self.mlp(x).view(x.shape[0], self.n_input_tokens, self.d_model))
        q = self.latents.unsqueeze(0).expand(x.shape[0], -1, -1)
        out, _ = self.attn(q, ctx, ctx, need_weights=False)
        return q + out
