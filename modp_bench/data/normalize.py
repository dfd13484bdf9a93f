"""Min-max normalisers, fitted on the training cells only (HPT's recipe: actions in [-1, 1]).

One normaliser per agent for actions and for the agent part of the observation, one per env for the env part
(the stems are keyed the same way, docs/training.md). Held-out cells reuse their agent's and their env's
normaliser, so nothing about a test cell leaks into training. A dimension that is constant over the training
data (range 0, e.g. a Fetch head joint that never moves) maps to 0 and de-normalises to its constant.

Everything is stored as plain tensors / strings (``state_dict``) so checkpoints load with ``weights_only=True``.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np
import torch

#: A range below this is treated as constant.
EPS = 1e-6


@dataclass
class MinMax:
    """``x -> 2 (x - low) / (high - low) - 1`` per dimension; constant dimensions map to 0."""

    low: torch.Tensor
    high: torch.Tensor

    @classmethod
    def fit(cls, arrays: Iterable[np.ndarray | torch.Tensor]) -> MinMax:
        """Fit on the rows of one or more ``[N, D]`` arrays (all with the same D)."""
        rows = [
            torch.as_tensor(np.asarray(a), dtype=torch.float64).reshape(-1, np.asarray(a).shape[-1]) for a in arrays
        ]
        if not rows or sum(r.shape[0] for r in rows) == 0:
            raise ValueError("cannot fit a normaliser on no data")
        x = torch.cat(rows)
        if not torch.isfinite(x).all():
            raise ValueError("non-finite values in the data to normalise")
        return cls(x.min(0).values.float(), x.max(0).values.float())

    @property
    def dim(self) -> int:
        return int(self.low.numel())

    def _scale(self) -> tuple[torch.Tensor, torch.Tensor]:
        rng = self.high - self.low
        const = rng < EPS
        return torch.where(const, torch.ones_like(rng), rng), const

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        rng, const = self._scale()
        low = self.low.to(x.device, x.dtype)
        y = 2.0 * (x - low) / rng.to(x.device, x.dtype) - 1.0
        return torch.where(const.to(x.device), torch.zeros_like(y), y)

    def denormalize(self, y: torch.Tensor) -> torch.Tensor:
        rng, const = self._scale()
        low = self.low.to(y.device, y.dtype)
        x = (y + 1.0) * 0.5 * rng.to(y.device, y.dtype) + low
        return torch.where(const.to(y.device), low.expand_as(x), x)

    def state_dict(self) -> dict[str, torch.Tensor]:
        return {"low": self.low.clone(), "high": self.high.clone()}

    @classmethod
    def from_state_dict(cls, d: Mapping[str, torch.Tensor]) -> MinMax:
        return cls(torch.as_tensor(d["low"]).float(), torch.as_tensor(d["high"]).float())


class Normalizers:
    """The three families of normalisers of a run: ``actions[agent]``, ``agent_obs[agent]``, ``env_obs[env]``."""

    FAMILIES = ("actions", "agent_obs", "env_obs")

    def __init__(
        self,
        actions: dict[str, MinMax] | None = None,
        agent_obs: dict[str, MinMax] | None = None,
        env_obs: dict[str, MinMax] | None = None,
    ) -> None:
        self.actions = dict(actions or {})
        self.agent_obs = dict(agent_obs or {})
        self.env_obs = dict(env_obs or {})

    @classmethod
    def fit(cls, episodes_by_cell: Mapping[tuple[str, str], list]) -> Normalizers:
        """Fit from ``{(agent, env): [Episode, ...]}`` of the **training** cells (docs/architecture.md, Episode)."""
        acts: dict[str, list] = {}
        aobs: dict[str, list] = {}
        eobs: dict[str, list] = {}
        for (agent, env), episodes in episodes_by_cell.items():
            for ep in episodes:
                acts.setdefault(agent, []).append(ep.actions)
                aobs.setdefault(agent, []).append(ep.agent_obs)
                eobs.setdefault(env, []).append(ep.env_obs)
        return cls(
            {k: MinMax.fit(v) for k, v in acts.items()},
            {k: MinMax.fit(v) for k, v in aobs.items()},
            {k: MinMax.fit(v) for k, v in eobs.items()},
        )

    def check(self, agent: str, env: str) -> None:
        """Raise KeyError naming what is missing when a cell's agent or env was not in the training data."""
        missing = [f"agent {agent}" for fam in (self.actions, self.agent_obs) if agent not in fam][:1]
        missing += [f"env {env}"] if env not in self.env_obs else []
        if missing:
            raise KeyError(f"no normaliser for {' and '.join(missing)} (not in the training cells)")

    def state_dict(self) -> dict[str, dict[str, dict[str, torch.Tensor]]]:
        return {fam: {k: m.state_dict() for k, m in getattr(self, fam).items()} for fam in self.FAMILIES}

    @classmethod
    def from_state_dict(cls, d: Mapping) -> Normalizers:
        return cls(*({k: MinMax.from_state_dict(v) for k, v in d[fam].items()} for fam in cls.FAMILIES))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Normalizers):
            return NotImplemented
        a, b = self.state_dict(), other.state_dict()
        return all(
            a[f].keys() == b[f].keys()
            and all(torch.equal(a[f][k][s], b[f][k][s]) for k in a[f] for s in ("low", "high"))
            for f in self.FAMILIES
        )
