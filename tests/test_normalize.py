"""Min-max normalisers: range, constant dims, round-trip, state_dict round-trip through a weights-only file."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
import torch

from modp_bench.data.normalize import MinMax, Normalizers


@dataclass
class Ep:  # the documented Episode fields (docs/architecture.md, "Trajectory store")
    agent_obs: np.ndarray
    env_obs: np.ndarray
    actions: np.ndarray
    seed: int = 0
    success: bool = True


def test_minmax_maps_to_unit_range_and_back() -> None:
    rng = np.random.default_rng(0)
    x = (rng.normal(size=(50, 5)) * [1, 10, 0.1, 3, 100]).astype(np.float32)
    x[:, 3] = 2.5  # a constant dimension
    m = MinMax.fit([x[:20], x[20:]])
    y = m.normalize(torch.from_numpy(x))
    assert torch.allclose(y[:, [0, 1, 2, 4]].amin(0), -torch.ones(4))
    assert torch.allclose(y[:, [0, 1, 2, 4]].amax(0), torch.ones(4))
    assert torch.all(y[:, 3] == 0)  # constant -> 0, no division by zero
    back = m.denormalize(y)
    assert torch.allclose(back, torch.from_numpy(x), rtol=1e-5, atol=1e-4)
    # anything the head outputs for a constant dim de-normalises to the constant
    assert torch.all(m.denormalize(torch.full((3, 5), 0.7))[:, 3] == 2.5)


def test_minmax_rejects_bad_data() -> None:
    with pytest.raises(ValueError):
        MinMax.fit([np.zeros((0, 3))])
    with pytest.raises(ValueError):
        MinMax.fit([np.array([[np.nan, 1.0]])])


def test_normalizers_keyed_by_agent_and_env_and_state_dict_round_trip(tmp_path) -> None:
    rng = np.random.default_rng(1)

    def ep(da: int, de: int, a: int, scale: float) -> Ep:
        return Ep(rng.normal(size=(7, da)) * scale, rng.normal(size=(7, de)), rng.uniform(-scale, scale, (7, a)))

    data = {("a4", "e4"): [ep(31, 10, 7, 1.0)], ("a4", "e5"): [ep(31, 14, 7, 2.0)], ("a5", "e4"): [ep(25, 10, 7, 3.0)]}
    n = Normalizers.fit(data)
    assert sorted(n.actions) == ["a4", "a5"] and sorted(n.agent_obs) == ["a4", "a5"]
    assert sorted(n.env_obs) == ["e4", "e5"]
    # the a4 action normaliser saw both a4 cells
    both = np.concatenate([data[("a4", "e4")][0].actions, data[("a4", "e5")][0].actions])
    assert np.allclose(n.actions["a4"].low.numpy(), both.min(0), atol=1e-6)
    n.check("a5", "e5")  # a held-out cell of seen agent and env is fine
    with pytest.raises(KeyError, match="agent a1"):
        n.check("a1", "e4")

    path = tmp_path / "norm.pt"
    torch.save(n.state_dict(), path)
    m = Normalizers.from_state_dict(torch.load(path, weights_only=True))
    assert m == n
    x = torch.randn(4, 7)
    assert torch.equal(m.actions["a5"].denormalize(x), n.actions["a5"].denormalize(x))
