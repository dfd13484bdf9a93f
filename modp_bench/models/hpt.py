"""HPT: Heterogeneous Pre-trained Transformers (Wang et al., NeurIPS 2024), the paper's baseline (Table 1, 2).

stems (keyed by agent and by env) -> shared trunk (pre-LN transformer, mean-pooled) -> heads (keyed by agent)
predicting an action chunk of ``horizon`` normalised actions (tanh), trained with smooth-L1 (HPT's recipe).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import torch
from torch import nn

from ..config import bounded
from ..errors import BenchError
from ..policies import register_policy
from .keyed import chunk_loss, chunk_output, grouped_call, keyed_heads, keyed_modules, mean_cell_loss
from .stems import CrossAttentionStem
from .trunk import FFNWeights, Trunk


@dataclass
class ModelConfig:
    """Sizes of an HPT policy. ``baselines/hpt.yaml`` holds named sizes (``default``, ``small``)."""

    d_model: int = bounded(128, ge=1)
    n_blocks: int = bounded(4, ge=1)
    n_heads: int = bounded(8, ge=1)
    n_latents: int = bounded(4, ge=1)
    n_input_tokens: int = bounded(4, ge=1)
    stem_hidden: int = bounded(256, ge=1)
    head_hidden: int = bounded(256, ge=1)
    horizon: int = bounded(8, ge=1)
    dropout: float = bounded(0.0, ge=0.0, lt=1.0)
    smooth_l1_beta: float = bounded(0.05, gt=0.0)

    def check(self, file: Path | str | None = None) -> None:
        if self.d_model % self.n_heads:
            raise BenchError(
                f"model.d_model {self.d_model} is not divisible by model.n_heads {self.n_heads}", file, "model.d_model"
            )

    def to_dict(self) -> dict:
        return asdict(self)


class HPTPolicy(nn.Module):
    """The HPT policy over a set of agents and envs with their observation/action sizes.

    ``agent_dims[a]`` = size of agent a's proprioception part, ``env_dims[e]`` = size of env e's part,
    ``action_dims[a]`` = agent a's action size. Every agent and env seen in training has a stem; a held-out cell
    ``(a, e)`` uses agent a's stem and head and env e's stem. ``sharing`` (an interface's, see
    :mod:`.keyed`) makes several ids use one stem or head part.
    """

    def __init__(
        self,
        cfg: ModelConfig,
        agent_dims: dict[str, int],
        env_dims: dict[str, int],
        action_dims: dict[str, int],
        sharing: dict | None = None,
    ) -> None:
        super().__init__()
        self.cfg = cfg
        self.agent_dims, self.env_dims, self.action_dims = dict(agent_dims), dict(env_dims), dict(action_dims)
        self.sharing = sharing

        def stem(in_dim: int) -> CrossAttentionStem:
            return CrossAttentionStem(
                in_dim, cfg.d_model, cfg.n_latents, cfg.n_input_tokens, cfg.stem_hidden, n_heads=4
            )

        def head(out_dim: int) -> nn.Module:
            return nn.Sequential(
                nn.Linear(cfg.d_model, cfg.head_hidden), nn.SiLU(), nn.Linear(cfg.head_hidden, out_dim)
            )

        self.agent_stems = keyed_modules(agent_dims, sharing and sharing["agent"], stem)
        self.env_stems = keyed_modules(env_dims, sharing and sharing["env"], stem)
        # Distinguishes agent tokens from env tokens in the trunk.
        self.type_embed = nn.Parameter(torch.zeros(2, cfg.d_model))
        self.trunk = Trunk(cfg.d_model, cfg.n_blocks, cfg.n_heads, cfg.dropout)
        self.heads = keyed_heads(action_dims, sharing and sharing["heads"], cfg.horizon, head)

    # -- pieces -------------------------------------------------------------------------------------------
    def tokens(self, agent_obs: torch.Tensor, env_obs: torch.Tensor, agent: str, env: str) -> torch.Tensor:
        """Stem tokens ``[B, 2 * n_latents, d]``: agent tokens then env tokens."""
        ta = self.agent_stems[agent](agent_obs) + self.type_embed[0]
        te = self.env_stems[env](env_obs) + self.type_embed[1]
        return torch.cat([ta, te], dim=1)

    def head(self, pooled: torch.Tensor, agent: str) -> torch.Tensor:
        """``pooled [*L, B, d] -> [*L, B, H, A]`` in (-1, 1)."""
        return self.head_output(self.heads[agent](pooled), agent)

    def head_output(self, raw: torch.Tensor, agent: str) -> torch.Tensor:
        """A head's raw output ``[*, H * A]`` as the action chunk ``[*, H, A]`` in (-1, 1)."""
        return chunk_output(raw, self.cfg.horizon, self.action_dims[agent])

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
        return chunk_loss(pred, target, valid, self.cfg.smooth_l1_beta)

    def forward_cells(self, batches: list[dict]) -> list[torch.Tensor]:
        """``forward`` of every CellBatch, computed with one call per distinct stem and head module and one trunk
        call (the same result as a call per cell, in fewer and larger calls)."""
        sizes = [int(b["agent_obs"].shape[0]) for b in batches]
        agents, envs = [b["agent"] for b in batches], [b["env"] for b in batches]
        ta = grouped_call(self.agent_stems, agents, [b["agent_obs"] for b in batches])
        te = grouped_call(self.env_stems, envs, [b["env_obs"] for b in batches])
        tokens = [
            torch.cat([a + self.type_embed[0], e + self.type_embed[1]], dim=1) for a, e in zip(ta, te, strict=True)
        ]
        pooled = self.trunk(torch.cat(tokens)).split(sizes)
        return grouped_call(self.heads, agents, list(pooled), post=lambda a, y: self.head_output(y, a))

    def compute_loss(self, batches: list[dict]) -> tuple[torch.Tensor, dict[str, float]]:
        """Mean over cells of each cell's loss (batches are balanced across training cells)."""
        return mean_cell_loss(self.forward_cells(batches), batches, self.cfg.smooth_l1_beta)

    @torch.no_grad()
    def act(self, agent_obs: torch.Tensor, env_obs: torch.Tensor, agent: str, env: str) -> torch.Tensor:
        """The first action of the predicted chunk, ``[B, A]`` normalised (HPT executes the first action)."""
        return self(agent_obs, env_obs, agent, env)[:, 0]


@register_policy("hpt", ModelConfig)
def build_hpt(cfg: ModelConfig, dims: tuple, sharing: dict | None) -> nn.Module:
    return HPTPolicy(cfg, *dims, sharing=sharing)
