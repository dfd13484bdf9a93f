"""HPT: Heterogeneous Pre-trained Transformers (Wang et al., NeurIPS 2024), the paper's baseline (Table 1, 2).

stems (keyed by agent and by env) -> shared trunk (pre-LN transformer, mean-pooled) -> heads (keyed by agent)
predicting an action chunk of ``horizon`` normalised actions (tanh), trained with smooth-L1 (HPT's recipe).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F
from torch import nn

from .stems import CrossAttentionStem
from .trunk import FFNWeights, Trunk


@dataclass
class ModelConfig:
    """Sizes of an HPT policy. ``baselines/hpt.yaml`` holds named sizes (``default``, ``small``)."""

    d_model: int = 128
    n_blocks: int = 4
    n_heads: int = 8
    n_latents: int = 4
    n_input_tokens: int = 4
    stem_hidden: int = 256
    head_hidden: int = 256
    horizon: int = 8
    dropout: float = 0.0
    smooth_l1_beta: float = 0.05

    def to_dict(self) -> dict:
        return asdict(self)


class HPTPolicy(nn.Module):
    """The HPT policy over a set of agents and envs with their observation/action sizes.

    ``agent_dims[a]`` = size of agent a's proprioception part, ``env_dims[e]`` = size of env e's part,
    ``action_dims[a]`` = agent a's action size. Every agent and env seen in training has a stem; a held-out cell
    ``(a, e)`` uses agent a's stem and head and env e's stem.
    """

    def __init__(
        self,
        cfg: ModelConfig,
        agent_dims: dict[str, int],
        env_dims: dict[str, int],
        action_dims: dict[str, int],
    ) -> None:
        super().__init__()
        self.cfg = cfg
        self.agent_dims, self.env_dims, self.action_dims = dict(agent_dims), dict(env_dims), dict(action_dims)

        def stem(in_dim: int) -> CrossAttentionStem:
            return CrossAttentionStem(
                in_dim, cfg.d_model, cfg.n_latents, cfg.n_input_tokens, cfg.stem_hidden, n_heads=4
            )

        self.agent_stems = nn.ModuleDict({a: stem(d) for a, d in agent_dims.items()})
        self.env_stems = nn.ModuleDict({e: stem(d) for e, d in env_dims.items()})
        # Distinguishes agent tokens from env tokens in the trunk.
        self.type_embed = nn.Parameter(torch.zeros(2, cfg.d_model))
        self.trunk = Trunk(cfg.d_model, cfg.n_blocks, cfg.n_heads, cfg.dropout)
        self.heads = nn.ModuleDict(
            {
                a: nn.Sequential(
                    nn.Linear(cfg.d_model, cfg.head_hidden),
                    nn.SiLU(),
                    nn.Linear(cfg.head_hidden, cfg.horizon * n),
                )
                for a, n in action_dims.items()
            }
        )

    # -- pieces -------------------------------------------------------------------------------------------
    def tokens(self, agent_obs: torch.Tensor, env_obs: torch.Tensor, agent: str, env: str) -> torch.Tensor:
        """Stem tokens ``[B, 2 * n_latents, d]``: agent tokens then env tokens."""
        ta = self.agent_stems[agent](agent_obs) + self.type_embed[0]
        te = self.env_stems[env](env_obs) + self.type_embed[1]
        return torch.cat([ta, te], dim=1)

    def head(self, pooled: torch.Tensor, agent: str) -> torch.Tensor:
        """``pooled [*L, B, d] -> [*L, B, H, A]`` in (-1, 1)."""
        out = torch.tanh(self.heads[agent](pooled))
        return out.view(*pooled.shape[:-1], self.cfg.horizon, self.action_dims[agent])

    def forward(
        self,
        agent_obs: torch.Tensor,
        env_obs: torch.Tensor,
        agent: str,
        env: str,
        ffn_weights: list[FFNWeights] | None = None,
    ) -> torch.Tensor:
        """Normalised action chunk ``[B, H, A]`` for one cell."""
        return self.head(self.trunk(self.tokens(agent_obs, env_obs, agent, env), ffn_weights), agent)

    # -- training -----------------------------------------------------------------------------------------
    def action_loss(self, pred: torch.Tensor, target: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """Smooth-L1 (β = ``smooth_l1_beta``) over valid chunk steps, as HPT."""
        per = F.smooth_l1_loss(pred, target, beta=self.cfg.smooth_l1_beta, reduction="none").mean(-1)
        w = valid.to(per.dtype)
        return (per * w).sum() / w.sum().clamp_min(1.0)

    def forward_cells(self, batches: list[dict]) -> list[torch.Tensor]:
        """``forward`` of every CellBatch, computed with one stem call per agent / env, one trunk call and one
        head call per agent (the same result as a call per cell, in fewer and larger calls)."""
        sizes = [int(b["agent_obs"].shape[0]) for b in batches]
        by_agent: dict[str, list[int]] = {}
        by_env: dict[str, list[int]] = {}
        for i, b in enumerate(batches):
            by_agent.setdefault(b["agent"], []).append(i)
            by_env.setdefault(b["env"], []).append(i)

        def grouped(groups: dict[str, list[int]], fn, xs: list[torch.Tensor]) -> list[torch.Tensor]:
            out: list[torch.Tensor] = [torch.empty(0)] * len(batches)
            for name, idx in groups.items():
                for i, y in zip(
                    idx, fn(name, torch.cat([xs[i] for i in idx])).split([sizes[i] for i in idx]), strict=True
                ):
                    out[i] = y
            return out

        ta = grouped(
            by_agent, lambda a, x: self.agent_stems[a](x) + self.type_embed[0], [b["agent_obs"] for b in batches]
        )
        te = grouped(by_env, lambda e, x: self.env_stems[e](x) + self.type_embed[1], [b["env_obs"] for b in batches])
        pooled = self.trunk(torch.cat([torch.cat([a, e], dim=1) for a, e in zip(ta, te, strict=True)])).split(sizes)
        return grouped(by_agent, lambda a, x: self.head(x, a), list(pooled))

    def compute_loss(self, batches: list[dict]) -> tuple[torch.Tensor, dict[str, float]]:
        """Mean over cells of each cell's loss (batches are balanced across training cells)."""
        preds = self.forward_cells(batches)
        losses = [self.action_loss(p, b["actions"], b["valid"]) for p, b in zip(preds, batches, strict=True)]
        loss = torch.stack(losses).mean()
        return loss, {"loss": float(loss.detach()), "action_loss": float(loss.detach())}

    @torch.no_grad()
    def act(self, agent_obs: torch.Tensor, env_obs: torch.Tensor, agent: str, env: str) -> torch.Tensor:
        """The first action of the predicted chunk, ``[B, A]`` normalised (HPT executes the first action)."""
        return self(agent_obs, env_obs, agent, env)[:, 0]
