"""Input layers and action heads looked up by agent id and env id, shared where an interface says so.

A policy is built over the agents and envs of its training cells. ``sharing`` (from
:meth:`modp_bench.interface.Interface.sharing`) maps each id to the key of the module it uses; ids with the
same key get the *same* module object, so a ``ModuleDict`` keyed by id aliases it (its parameters are
trained once, by every cell that uses it). Without ``sharing`` every id has its own module.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn


def keyed_modules(dims: Mapping[str, int], keys: Mapping[str, str] | None, make: Callable[[int], nn.Module]):
    """``ModuleDict`` id -> module, one module per key (``make(in_dim)``); ids of one key must agree on dim."""
    by_key: dict[str, nn.Module] = {}
    key_dim: dict[str, int] = {}
    out = {}
    for ident, dim in dims.items():
        key = keys[ident] if keys is not None else ident
        if key in key_dim and key_dim[key] != dim:
            raise ValueError(
                f"{ident} and another id share module {key!r} with different sizes ({dim}, {key_dim[key]})"
            )
        if key not in by_key:
            by_key[key], key_dim[key] = make(int(dim)), int(dim)
        out[ident] = by_key[key]
    return nn.ModuleDict(out)


class ComposedHead(nn.Module):
    """An agent's action head made of several (possibly shared) parts, each ``[*, d] -> [*, H * n_i]``; the
    output is ``[*, H * A]`` with the parts side by side along the action axis (in the interface's order)."""

    def __init__(self, parts: list[nn.Module], sizes: list[int], horizon: int) -> None:
        super().__init__()
        self.parts = nn.ModuleList(parts)
        self.sizes, self.horizon = list(sizes), int(horizon)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        lead = x.shape[:-1]
        outs = [p(x).view(*lead, self.horizon, n) for p, n in zip(self.parts, self.sizes, strict=True)]
        return torch.cat(outs, -1).reshape(*lead, -1)


def keyed_heads(
    action_dims: Mapping[str, int],
    layouts: Mapping[str, list] | None,
    horizon: int,
    make: Callable[[int], nn.Module],
) -> nn.ModuleDict:
    """``ModuleDict`` agent -> head ``[*, d] -> [*, H * A]``; ``make(out_dim)`` builds one part. With
    ``layouts`` (agent -> ``[[key, size], ...]``) parts of the same key are one shared module."""
    if layouts is None:
        return nn.ModuleDict({a: make(horizon * n) for a, n in action_dims.items()})
    parts: dict[str, nn.Module] = {}
    composed: dict[tuple, nn.Module] = {}
    heads = {}
    for agent, n in action_dims.items():
        layout = tuple((str(k), int(s)) for k, s in layouts[agent])
        if sum(s for _, s in layout) != n:
            raise ValueError(f"head layout of {agent} covers {sum(s for _, s in layout)} of {n} action entries")
        for key, size in layout:
            parts.setdefault(key, make(horizon * size))
        if len(layout) == 1:
            heads[agent] = parts[layout[0][0]]
        else:
            sizes = [s for _, s in layout]
            composed.setdefault(layout, ComposedHead([parts[k] for k, _ in layout], sizes, horizon))
            heads[agent] = composed[layout]
    return nn.ModuleDict(heads)


def group_by_module(ids: list[str], modules: nn.ModuleDict) -> dict[int, list[int]]:
    """Positions of ``ids`` grouped by the module object each id uses (one call per shared module)."""
    groups: dict[int, list[int]] = {}
    for i, ident in enumerate(ids):
        groups.setdefault(id(modules[ident]), []).append(i)
    return groups


def grouped_call(modules: nn.ModuleDict, ids: list[str], xs: list[torch.Tensor], post: Any = None):
    """``modules[ids[i]](xs[i])`` for every i, in one call per distinct module (inputs concatenated)."""
    sizes = [int(x.shape[0]) for x in xs]
    out: list[torch.Tensor] = [torch.empty(0)] * len(xs)
    for idx in group_by_module(ids, modules).values():
        y = modules[ids[idx[0]]](torch.cat([xs[i] for i in idx]))
        if post is not None:
            y = post(ids[idx[0]], y)
        for i, part in zip(idx, y.split([sizes[i] for i in idx]), strict=True):
            out[i] = part
    return out


def chunk_output(raw: torch.Tensor, horizon: int, action_dim: int) -> torch.Tensor:
    """A head's raw output ``[*, H * A]`` as the action chunk ``[*, H, A]`` in (-1, 1)."""
    return torch.tanh(raw).view(*raw.shape[:-1], horizon, action_dim)


def mean_cell_loss(preds: list[torch.Tensor], batches: list[dict], beta: float):
    """Mean over cells of each cell's :func:`chunk_loss` (batches are balanced across training cells), and the
    logs ``{"loss", "action_loss"}``."""
    losses = [chunk_loss(p, b["actions"], b["valid"], beta) for p, b in zip(preds, batches, strict=True)]
    loss = torch.stack(losses).mean()
    return loss, {"loss": float(loss.detach()), "action_loss": float(loss.detach())}


def chunk_loss(pred: torch.Tensor, target: torch.Tensor, valid: torch.Tensor, beta: float) -> torch.Tensor:
    """Smooth-L1 (β = ``beta``) over valid chunk steps, as HPT; ``pred``/``target`` ``[B, H, A]``."""
    per = F.smooth_l1_loss(pred, target, beta=beta, reduction="none").mean(-1)
    w = valid.to(per.dtype)
    return (per * w).sum() / w.sum().clamp_min(1.0)
