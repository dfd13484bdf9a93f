"""Normalisers, fitted on the training cells only: min-max (HPT's recipe: actions in [-1, 1]) and z-score.

One normaliser per agent for actions and for the agent part of the observation, one per env for the env part
(the stems are keyed the same way, docs/training.md); an interface (:mod:`modp_bench.interface`) may pool
several agents or envs into one normaliser. Held-out cells reuse their agent's and their env's normaliser, so
nothing about a test cell leaks into training. A dimension that is constant over the training data (range 0,
e.g. a Fetch head joint that never moves) maps to 0 and de-normalises to its constant. A nearly constant one
(a quaternion entry that varies by 0.002) is scaled by at least :data:`MIN_SCALE`, not by its own tiny range,
so that a held-out input a little outside it does not reach the policy as a value in the hundreds.

Everything is stored as plain tensors / strings (``state_dict``) so checkpoints load with ``weights_only=True``.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

#: A range below this is treated as constant.
EPS = 1e-6
#: The smallest range (min-max) or standard deviation (z-score) a non-constant dimension is scaled by: the
#: observations and actions are metres, radians and normalised controller units, where 0.01 is a small change.
MIN_SCALE = 1e-2


def _stack(arrays: Iterable[np.ndarray | torch.Tensor]) -> torch.Tensor:
    rows = [torch.as_tensor(np.asarray(a), dtype=torch.float64).reshape(-1, np.asarray(a).shape[-1]) for a in arrays]
    if not rows or sum(r.shape[0] for r in rows) == 0:
        raise ValueError("cannot fit a normaliser on no data")
    x = torch.cat(rows)
    if not torch.isfinite(x).all():
        raise ValueError("non-finite values in the data to normalise")
    return x


@dataclass
class MinMax:
    """``x -> 2 (x - mid) / max(high - low, MIN_SCALE)`` per dimension, ``mid = (low + high) / 2`` (``[-1, 1]``
    over the data); constant dimensions map to 0."""

    low: torch.Tensor
    high: torch.Tensor

    @classmethod
    def fit(cls, arrays: Iterable[np.ndarray | torch.Tensor]) -> MinMax:
        """Fit on the rows of one or more ``[N, D]`` arrays (all with the same D)."""
        x = _stack(arrays)
        return cls(x.min(0).values.float(), x.max(0).values.float())

    @property
    def dim(self) -> int:
        return int(self.low.numel())

    def _scale(self) -> tuple[torch.Tensor, torch.Tensor]:
        rng = self.high - self.low
        const = rng < EPS
        return torch.where(const, torch.ones_like(rng), rng.clamp_min(MIN_SCALE)), const

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        rng, const = self._scale()
        mid = (0.5 * (self.low + self.high)).to(x.device, x.dtype)
        y = 2.0 * (x - mid) / rng.to(x.device, x.dtype)
        return torch.where(const.to(x.device), torch.zeros_like(y), y)

    def denormalize(self, y: torch.Tensor) -> torch.Tensor:
        rng, const = self._scale()
        mid = (0.5 * (self.low + self.high)).to(y.device, y.dtype)
        x = y * 0.5 * rng.to(y.device, y.dtype) + mid
        return torch.where(const.to(y.device), self.low.to(y.device, y.dtype).expand_as(x), x)

    def state_dict(self) -> dict[str, torch.Tensor]:
        return {"low": self.low.clone(), "high": self.high.clone()}

    @classmethod
    def from_state_dict(cls, d: Mapping[str, torch.Tensor]) -> MinMax:
        return cls(torch.as_tensor(d["low"]).float(), torch.as_tensor(d["high"]).float())

    def select(self, idx: slice) -> MinMax:
        return MinMax(self.low[idx].clone(), self.high[idx].clone())

    @classmethod
    def concat(cls, parts: list[MinMax]) -> MinMax:
        return cls(torch.cat([p.low for p in parts]), torch.cat([p.high for p in parts]))


@dataclass
class ZScore:
    """``x -> (x - mean) / max(std, MIN_SCALE)`` per dimension; constant dimensions map to 0."""

    mean: torch.Tensor
    std: torch.Tensor

    @classmethod
    def fit(cls, arrays: Iterable[np.ndarray | torch.Tensor]) -> ZScore:
        """Fit on the rows of one or more ``[N, D]`` arrays (all with the same D)."""
        x = _stack(arrays)
        return cls(x.mean(0).float(), x.std(0, unbiased=False).float())

    @property
    def dim(self) -> int:
        return int(self.mean.numel())

    def _scale(self) -> tuple[torch.Tensor, torch.Tensor]:
        const = self.std < EPS
        return torch.where(const, torch.ones_like(self.std), self.std.clamp_min(MIN_SCALE)), const

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        std, const = self._scale()
        y = (x - self.mean.to(x.device, x.dtype)) / std.to(x.device, x.dtype)
        return torch.where(const.to(x.device), torch.zeros_like(y), y)

    def denormalize(self, y: torch.Tensor) -> torch.Tensor:
        std, _ = self._scale()
        return y * std.to(y.device, y.dtype) + self.mean.to(y.device, y.dtype)

    def state_dict(self) -> dict[str, torch.Tensor]:
        return {"mean": self.mean.clone(), "std": self.std.clone()}

    @classmethod
    def from_state_dict(cls, d: Mapping[str, torch.Tensor]) -> ZScore:
        return cls(torch.as_tensor(d["mean"]).float(), torch.as_tensor(d["std"]).float())


KINDS = {"minmax": MinMax, "zscore": ZScore}


def from_state_dict(d: Mapping[str, torch.Tensor]) -> MinMax | ZScore:
    """A normaliser from its state dict (min-max holds ``low`` / ``high``, z-score ``mean`` / ``std``)."""
    return ZScore.from_state_dict(d) if "mean" in d else MinMax.from_state_dict(d)


class Normalizers:
    """The three families of normalisers of a run: ``actions[agent]``, ``agent_obs[agent]``, ``env_obs[env]``."""

    FAMILIES = ("actions", "agent_obs", "env_obs")

    def __init__(
        self,
        actions: dict[str, MinMax] | None = None,
        agent_obs: dict[str, MinMax | ZScore] | None = None,
        env_obs: dict[str, MinMax | ZScore] | None = None,
    ) -> None:
        self.actions = dict(actions or {})
        self.agent_obs = dict(agent_obs or {})
        self.env_obs = dict(env_obs or {})

    @classmethod
    def fit(cls, episodes_by_cell: Mapping[tuple[str, str], list], interface: Any = None) -> Normalizers:
        """Fit from ``{(agent, env): [Episode, ...]}`` of the **training** cells (docs/architecture.md, Episode),
        their observations and actions already encoded by ``interface``. The interface (default: one normaliser
        per agent and per env, min-max) says which agents and envs pool their data (``agent_key``, ``env_key``,
        ``head_layout``) and which kind normalises the observation parts (``obs_normalizer``)."""
        akey = interface.agent_key if interface is not None else (lambda a: a)
        ekey = interface.env_key if interface is not None else (lambda e: e)
        kind = KINDS[getattr(interface, "obs_normalizer", "minmax")]
        aobs: dict[str, list] = {}
        eobs: dict[str, list] = {}
        layouts: dict[str, list[tuple[str, int]]] = {}
        heads: dict[str, list] = {}
        for (agent, env), episodes in episodes_by_cell.items():
            for ep in episodes:
                aobs.setdefault(akey(agent), []).append(ep.agent_obs)
                eobs.setdefault(ekey(env), []).append(ep.env_obs)
                n = int(np.asarray(ep.actions).shape[-1])
                layout = interface.head_layout(agent, n) if interface is not None else [(agent, n)]
                layouts[agent] = layout
                start = 0
                for key, size in layout:
                    heads.setdefault(key, []).append(np.asarray(ep.actions)[:, start : start + size])
                    start += size
        head_norm = {k: MinMax.fit(v) for k, v in heads.items()}
        fitted_a = {k: kind.fit(v) for k, v in aobs.items()}
        fitted_e = {k: kind.fit(v) for k, v in eobs.items()}
        agents = sorted({a for a, _ in episodes_by_cell})
        envs = sorted({e for _, e in episodes_by_cell})
        return cls(
            {a: MinMax.concat([head_norm[k] for k, _ in layouts[a]]) for a in agents},
            {a: fitted_a[akey(a)] for a in agents},
            {e: fitted_e[ekey(e)] for e in envs},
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
        return cls(*({k: from_state_dict(v) for k, v in d[fam].items()} for fam in cls.FAMILIES))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Normalizers):
            return NotImplemented
        a, b = self.state_dict(), other.state_dict()
        return all(
            a[f].keys() == b[f].keys()
            and all(a[f][k].keys() == b[f][k].keys() for k in a[f])
            and all(torch.equal(a[f][k][s], b[f][k][s]) for k in a[f] for s in a[f][k])
            for f in self.FAMILIES
        )
