"""The balanced multi-cell action-chunk dataset (HPT's recipe on the grid's training cells).

A sample is the observation at step t and the action chunk ``a_t .. a_{t+H-1}`` of the same episode, with a
``valid`` mask that is False past the episode's end (those targets are padded with the last action and carry no
loss). Every training step draws the same number of samples from *each* cell (``train.batch_per_cell``, or
``batch_size // n_cells``), so a cell with long episodes or many demonstrations does not dominate
(docs/training.md, "Balanced batches").

Sampling uses one seeded :class:`torch.Generator`; its state is part of the checkpoint, so a resumed run sees
exactly the batches an uninterrupted run would have seen.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import torch

from .normalize import Normalizers

Cell = tuple[str, str]


@dataclass
class CellArrays:
    """All samples of one cell, normalised: ``agent_obs [N, da]``, ``env_obs [N, de]``, ``actions [N, H, A]``,
    ``valid [N, H]``."""

    agent_obs: torch.Tensor
    env_obs: torch.Tensor
    actions: torch.Tensor
    valid: torch.Tensor

    def __len__(self) -> int:
        return int(self.agent_obs.shape[0])

    def take(self, idx: torch.Tensor) -> dict[str, torch.Tensor]:
        return {
            "agent_obs": self.agent_obs[idx],
            "env_obs": self.env_obs[idx],
            "actions": self.actions[idx],
            "valid": self.valid[idx],
        }


def chunk_episode(actions: np.ndarray, horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """``actions [T, A] -> (chunks [T, H, A], valid [T, H])``; chunk t holds ``a_t .. a_{t+H-1}``.

    Steps past the end repeat the last action and are marked invalid.
    """
    t_len = actions.shape[0]
    idx = np.arange(t_len)[:, None] + np.arange(horizon)[None, :]
    valid = idx < t_len
    return actions[np.minimum(idx, t_len - 1)], valid


def split_validation(episodes: Sequence, val_episodes: int) -> tuple[list, list]:
    """``(train, val)``: the last ``val_episodes`` episodes (by seed) are held out, keeping at least one for
    training."""
    eps = sorted(episodes, key=lambda e: e.seed)
    n_val = max(0, min(val_episodes, len(eps) - 1))
    return (eps[: len(eps) - n_val], eps[len(eps) - n_val :]) if n_val else (eps, [])


class ChunkDataset:
    """Training and validation samples of a set of cells.

    ``episodes_by_cell`` maps each training cell to its demonstrations (``Episode`` objects of
    :mod:`modp_bench.data.store`, observations split by ``interface``), whose raw actions ``interface``
    encodes (:mod:`modp_bench.interface`; default: as they are). The normalisers are fitted on the training
    episodes only, pooled as the interface says, unless given (a run that builds on another run, e.g. MoDP on
    its HPT base, passes the base's normalisers).
    """

    def __init__(
        self,
        episodes_by_cell: Mapping[Cell, Sequence],
        horizon: int,
        val_episodes: int = 2,
        normalizers: Normalizers | None = None,
        interface: Any = None,
    ) -> None:
        if not episodes_by_cell:
            raise ValueError("a dataset needs at least one cell")
        self.horizon = int(horizon)
        self.interface = interface
        self.cells: list[Cell] = sorted(episodes_by_cell)
        self.train_episodes: dict[Cell, list] = {}
        self.val_episodes: dict[Cell, list] = {}
        for cell in self.cells:
            eps = [e for e in episodes_by_cell[cell] if len(e.actions) > 0]
            if interface is not None:
                eps = [replace(e, actions=interface.encode_actions(e.actions, cell[0])) for e in eps]
            if not eps:
                raise ValueError(f"cell {cell[0]}:{cell[1]} has no non-empty episode")
            self.train_episodes[cell], self.val_episodes[cell] = split_validation(eps, val_episodes)
        self.normalizers = normalizers or Normalizers.fit(self.train_episodes, interface)
        self.train = {c: self._arrays(c, self.train_episodes[c]) for c in self.cells}
        self.val = {c: self._arrays(c, self.val_episodes[c]) for c in self.cells if self.val_episodes[c]}

    # -- construction -----------------------------------------------------------------------------------
    def _arrays(self, cell: Cell, episodes: Sequence) -> CellArrays:
        agent, env = cell
        self.normalizers.check(agent, env)
        aobs, eobs, acts, valid = [], [], [], []
        for ep in episodes:
            t_len = len(ep.actions)
            chunks, mask = chunk_episode(np.asarray(ep.actions, np.float32), self.horizon)
            aobs.append(np.asarray(ep.agent_obs, np.float32)[:t_len])
            eobs.append(np.asarray(ep.env_obs, np.float32)[:t_len])
            acts.append(chunks)
            valid.append(mask)
        n = self.normalizers
        return CellArrays(
            agent_obs=n.agent_obs[agent].normalize(torch.from_numpy(np.concatenate(aobs))),
            env_obs=n.env_obs[env].normalize(torch.from_numpy(np.concatenate(eobs))),
            actions=n.actions[agent].normalize(torch.from_numpy(np.concatenate(acts))),
            valid=torch.from_numpy(np.concatenate(valid)),
        )

    # -- facts --------------------------------------------------------------------------------------------
    def dims(self) -> tuple[dict[str, int], dict[str, int], dict[str, int]]:
        """``(agent_dims, env_dims, action_dims)`` for building a policy over these cells."""
        agent_dims, env_dims, action_dims = {}, {}, {}
        for (agent, env), arr in self.train.items():
            agent_dims[agent] = int(arr.agent_obs.shape[1])
            env_dims[env] = int(arr.env_obs.shape[1])
            action_dims[agent] = int(arr.actions.shape[2])
        return agent_dims, env_dims, action_dims

    def n_samples(self) -> dict[str, int]:
        return {f"{a}:{e}": len(arr) for (a, e), arr in self.train.items()}

    def sharing(self) -> dict | None:
        """The interface's stem / head sharing over these cells (None: one per agent and env, no interface)."""
        if self.interface is None:
            return None
        agent_dims, env_dims, action_dims = self.dims()
        return self.interface.sharing(sorted(agent_dims), sorted(env_dims), action_dims)

    def per_cell(self, batch_size: int, batch_per_cell: int = 0) -> int:
        """Samples per cell per step: ``batch_per_cell`` when positive, else ``batch_size`` split over the cells."""
        if batch_per_cell > 0:
            return int(batch_per_cell)
        return max(1, int(batch_size) // len(self.cells))

    # -- batches ------------------------------------------------------------------------------------------
    def sample(self, batch_size: int, generator: torch.Generator, batch_per_cell: int = 0) -> list[dict]:
        """One balanced training batch: :meth:`per_cell` samples (with replacement) from each cell, as a list
        of CellBatch dicts (docs/architecture.md)."""
        k = self.per_cell(batch_size, batch_per_cell)
        out = []
        for cell in self.cells:
            arr = self.train[cell]
            idx = torch.randint(len(arr), (k,), generator=generator)
            out.append({"agent": cell[0], "env": cell[1], **arr.take(idx)})
        return out

    def val_batches(self, max_per_cell: int = 256) -> list[dict]:
        """Fixed validation batches: up to ``max_per_cell`` evenly spaced held-out samples of each cell."""
        out = []
        for cell, arr in self.val.items():
            idx = torch.linspace(0, len(arr) - 1, min(len(arr), max_per_cell)).round().long()
            out.append({"agent": cell[0], "env": cell[1], **arr.take(idx)})
        return out


def to_device(batches: list[dict], device: torch.device | str) -> list[dict]:
    """Move the tensors of a list of CellBatch dicts to ``device``."""
    return [{k: (v.to(device) if isinstance(v, torch.Tensor) else v) for k, v in b.items()} for b in batches]
