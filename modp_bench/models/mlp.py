"""A keyed MLP behaviour-cloning baseline (the cheap policy beside HPT; ManiSkill3 ships BC).

input layers keyed by agent and by env (as HPT's stems, so a held-out cell can run) -> sum -> a shared MLP
trunk -> heads keyed by agent (or shared, :mod:`.keyed`) predicting an action chunk of ``horizon`` normalised
actions (tanh), trained with HPT's smooth-L1 on the same balanced batches.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn

from ..config import bounded
from ..policies import register_policy
from .keyed import chunk_output, grouped_call, keyed_heads, keyed_modules, mean_cell_loss


@dataclass
class MLPConfig:
    """Sizes of an MLP policy (``baselines/mlp.yaml``)."""

    width: int = bounded(256, ge=1)
    n_layers: int = bounded(3, ge=1)
    horizon: int = bounded(1, ge=1)
    dropout: float = bounded(0.0, ge=0.0, lt=1.0)
    smooth_l1_beta: float = bounded(0.05, gt=0.0)

    def to_dict(self) -> dict:
        return asdict(self)


class MLPPolicy(nn.Module):
    """``agent_in[a](agent_obs) + env_in[e](env_obs)`` -> ReLU MLP (``n_layers`` layers of ``width``, the
    input layer counted) -> ``heads[a]``. Same policy contract as :class:`~modp_bench.models.hpt.HPTPolicy`."""

    def __init__(
        self,
        cfg: MLPConfig,
        agent_dims: dict[str, int],
        env_dims: dict[str, int],
        action_dims: dict[str, int],
        sharing: dict | None = None,
    ) -> None:
        super().__init__()
        if cfg.width <= 0 or cfg.n_layers < 1 or cfg.horizon < 1:
            raise ValueError("MLP needs width > 0, n_layers >= 1, horizon >= 1")
        self.cfg = cfg
        self.agent_dims, self.env_dims, self.action_dims = dict(agent_dims), dict(env_dims), dict(action_dims)
        self.sharing = sharing
        w = cfg.width
        self.agent_in = keyed_modules(agent_dims, sharing and sharing["agent"], lambda d: nn.Linear(d, w))
        self.env_in = keyed_modules(env_dims, sharing and sharing["env"], lambda d: nn.Linear(d, w))
        layers: list[nn.Module] = [nn.ReLU(), nn.Dropout(cfg.dropout)]
        for _ in range(cfg.n_layers - 1):
            layers += [nn.Linear(w, w), nn.ReLU(), nn.Dropout(cfg.dropout)]
        self.body = nn.Sequential(*layers)  # the shared ReLU layers (not a trunk --init could load)
        self.heads = keyed_heads(action_dims, sharing and sharing["heads"], cfg.horizon, lambda n: nn.Linear(w, n))

    def head_output(self, raw: torch.Tensor, agent: str) -> torch.Tensor:
        return chunk_output(raw, self.cfg.horizon, self.action_dims[agent])

    def forward(self, agent_obs: torch.Tensor, env_obs: torch.Tensor, agent: str, env: str) -> torch.Tensor:
        """Normalised action chunk ``[B, H, A]`` for one cell."""
        h = self.body(self.agent_in[agent](agent_obs) + self.env_in[env](env_obs))
        return self.head_output(self.heads[agent](h), agent)

    def forward_cells(self, batches: list[dict]) -> list[torch.Tensor]:
        """``forward`` of every CellBatch in one call per distinct input / head module and one trunk call."""
        agents, envs = [b["agent"] for b in batches], [b["env"] for b in batches]
        xa = grouped_call(self.agent_in, agents, [b["agent_obs"] for b in batches])
        xe = grouped_call(self.env_in, envs, [b["env_obs"] for b in batches])
        sizes = [int(x.shape[0]) for x in xa]
        h = self.body(torch.cat([a + e for a, e in zip(xa, xe, strict=True)])).split(sizes)
        return grouped_call(self.heads, agents, list(h), post=lambda a, y: self.head_output(y, a))

    def compute_loss(self, batches: list[dict]) -> tuple[torch.Tensor, dict[str, float]]:
        """Mean over cells of each cell's smooth-L1 chunk loss (batches are balanced across training cells)."""
        return mean_cell_loss(self.forward_cells(batches), batches, self.cfg.smooth_l1_beta)

    @torch.no_grad()
    def act(self, agent_obs: torch.Tensor, env_obs: torch.Tensor, agent: str, env: str) -> torch.Tensor:
        """The first action of the predicted chunk, ``[B, A]`` normalised."""
        return self(agent_obs, env_obs, agent, env)[:, 0]


@register_policy("mlp", MLPConfig)
def build_mlp(cfg: MLPConfig, dims: tuple, sharing: dict | None) -> nn.Module:
    return MLPPolicy(cfg, *dims, sharing=sharing)
