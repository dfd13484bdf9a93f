"""How a policy's action chunks are executed at evaluation (modp_bench/evaluate.py): the first action, or ACT's
temporal ensemble per episode."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from modp_bench.data.normalize import MinMax, Normalizers
from modp_bench.evaluate import PolicyActor, TemporalEnsemble

H = 3


def chunk(t: int) -> torch.Tensor:
    """The chunk predicted at step t: entry i (for step t + i) is 10 t + i, one action number."""
    return torch.tensor([[10.0 * t + i] for i in range(H)])


def test_the_ensemble_averages_the_predictions_for_this_step_oldest_weighted_most() -> None:
    ens = TemporalEnsemble(decay=0.5)
    assert ens(chunk(0)).item() == 0.0  # one chunk: its first action
    # step 1: chunk 0's entry 1 (= 1, weight 1) and chunk 1's entry 0 (= 10, weight e^-0.5)
    assert ens(chunk(1)).item() == pytest.approx((1 + 10 * math.exp(-0.5)) / (1 + math.exp(-0.5)))
    ens(chunk(2))
    # step 3: only the H newest chunks cover it (1, 2, 3: entries 12, 21, 30)
    w = [math.exp(-0.5 * i) for i in range(3)]
    want = (12 * w[0] + 21 * w[1] + 30 * w[2]) / sum(w)
    assert ens(chunk(3)).item() == pytest.approx(want)


def test_a_negative_decay_weighs_the_newest_chunk_most() -> None:
    ens = TemporalEnsemble(decay=-50.0)
    for t in range(4):
        out = ens(chunk(t)).item()
    assert out == pytest.approx(30.0)  # the newest chunk's first action


class _Chunks(torch.nn.Module):
    """A policy whose chunk for step t of an episode reads t from the agent observation: [10 t + i]."""

    def forward(self, a: torch.Tensor, e: torch.Tensor, agent: str, env: str) -> torch.Tensor:
        t = a[:, :1] * 100
        return torch.stack([10 * t + i for i in range(H)], dim=1) / 100  # [B, H, 1], inside [-1, 1]


def _actor(mode: str) -> PolicyActor:
    ident = MinMax(torch.tensor([-1.0]), torch.tensor([1.0]))  # maps [-1, 1] to itself
    n = Normalizers({"a": ident}, {"a": ident}, {"e": ident})
    return PolicyActor(_Chunks(), n, "a", "e", chunk_execution=mode, ensemble_decay=0.01)


def test_first_executes_the_newest_chunk_s_first_action() -> None:
    actor = _actor("first")
    out = actor.act_arrays(np.array([[0.03], [0.05]]), np.zeros((2, 1)))
    assert np.allclose(out[:, 0], [0.3, 0.5])


def test_the_ensemble_keeps_one_history_per_episode_key() -> None:
    actor = _actor("ensemble")
    for key in ("x", "y"):
        actor.start_episode(key)
    lockstep = []
    for t in range(4):  # two episodes stepped together, episode y one step behind
        obs = np.array([[t / 100], [max(t - 1, 0) / 100]])
        lockstep.append(actor.act_arrays(obs, np.zeros((2, 1)), ["x", "y"])[:, 0])
    alone = _actor("ensemble")
    alone.start_episode("x")
    xs = [alone.act_arrays(np.array([[t / 100]]), np.zeros((1, 1)), ["x"])[0, 0] for t in range(4)]
    assert np.allclose([row[0] for row in lockstep], xs)
    ens = TemporalEnsemble(0.01)
    want = [ens(chunk(t) / 100).item() for t in range(4)]
    assert np.allclose(xs, want, atol=1e-6)
    with pytest.raises(ValueError, match="episode key"):
        actor.act_arrays(np.zeros((2, 1)), np.zeros((2, 1)))


def test_an_unknown_chunk_execution_is_refused() -> None:
    with pytest.raises(ValueError, match="chunk_execution"):
        _actor("last")
