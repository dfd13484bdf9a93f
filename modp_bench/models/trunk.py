"""The shared trunk: pre-LN transformer blocks, mean-pooled (HPT).

The FFN weights of every block can be overridden per call (``ffn_weights``). MoDP's policy prototypes are the
trunk with masked FFN weights ``M_kl ⊙ W`` (Eq. 8), and the exact mixture (Eq. 10) runs all prototype pairs in
one batched call: override weights may carry leading dimensions ``[*L, out, in]`` matching leading dimensions of
the input ``[*L, B, T, d]``.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

FFNWeights = tuple[torch.Tensor, torch.Tensor]  # (W1 [*L, 4d, d], W2 [*L, d, 4d])


class Block(nn.Module):
    """Pre-LN transformer block: ``x + MHA(LN(x))``, then ``x + FFN(LN(x))`` with FFN = fc2(GELU(fc1(.)))."""

    def __init__(self, d_model: int, n_heads: int, mlp_ratio: int = 4, dropout: float = 0.0) -> None:
        super().__init__()
        self.ln1 = nn.LayerNorm(d_model)
        self.attn = nn.MultiheadAttention(d_model, n_heads, dropout=dropout, batch_first=True)
        self.ln2 = nn.LayerNorm(d_model)
        self.fc1 = nn.Linear(d_model, mlp_ratio * d_model)
        self.fc2 = nn.Linear(mlp_ratio * d_model, d_model)
        self.dropout = nn.Dropout(dropout)

    def ffn(self, h: torch.Tensor, weights: FFNWeights | None = None) -> torch.Tensor:
        if weights is None:
            return self.fc2(self.dropout(F.gelu(self.fc1(h))))
        w1, w2 = weights
        u = torch.einsum("...td,...od->...to", h, w1) + self.fc1.bias
        u = self.dropout(F.gelu(u))
        return torch.einsum("...td,...od->...to", u, w2) + self.fc2.bias

    def forward(self, x: torch.Tensor, ffn_weights: FFNWeights | None = None) -> torch.Tensor:
        lead, (t, d) = x.shape[:-2], x.shape[-2:]
        flat = x.reshape(-1, t, d)
        h = self.ln1(flat)
        a, _ = self.attn(h, h, h, need_weights=False)
        x = (flat + self.dropout(a)).reshape(*lead, t, d)
        if ffn_weights is not None:
            # weights [*L, out, in] against x [*L, B, T, d]: give the weights a broadcast batch axis.
            ffn_weights = (ffn_weights[0].unsqueeze(-3), ffn_weights[1].unsqueeze(-3))
        return x + self.dropout(self.ffn(self.ln2(x), ffn_weights))


class Trunk(nn.Module):
    """``n_blocks`` pre-LN blocks followed by a final LayerNorm and mean pooling over tokens."""

    def __init__(self, d_model: int = 128, n_blocks: int = 4, n_heads: int = 8, dropout: float = 0.0) -> None:
        super().__init__()
        self.d_model = d_model
        self.blocks = nn.ModuleList(Block(d_model, n_heads, dropout=dropout) for _ in range(n_blocks))
        self.ln_f = nn.LayerNorm(d_model)

    def ffn_parameters(self) -> list[tuple[nn.Parameter, nn.Parameter]]:
        """The FFN weight matrices ``W_ℓ`` of every block (the parameters PPD masks, Eq. 8)."""
        return [(b.fc1.weight, b.fc2.weight) for b in self.blocks]

    def forward(self, tokens: torch.Tensor, ffn_weights: list[FFNWeights] | None = None) -> torch.Tensor:
        """``tokens [*L, B, T, d] -> pooled [*L, B, d]``; ``ffn_weights`` overrides each block's FFN."""
        x = tokens
        for i, block in enumerate(self.blocks):
            x = block(x, None if ffn_weights is None else ffn_weights[i])
        return self.ln_f(x).mean(dim=-2)
