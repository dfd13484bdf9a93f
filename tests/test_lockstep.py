"""The lockstep harness (modp_bench/evaluate.py, ``eval.parallel_envs``) against single-env evaluation, on two
held-out cells of the ``tiny`` sub-grid: every episode has the same seed, outcomes and length, and the same first
action up to the float rounding of a batched policy call (``eval_cells.json``'s per-episode records) for a
trained policy; the scripted expert, which always runs one env, gives the same episodes bit for bit in two
invocations; and an env that has run an episode starts the next one exactly as a fresh env does."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from helpers import TINY_TRAIN, collect_tiny, run_args, run_cli

from modp_bench.grid.config import load_grid

pytestmark = pytest.mark.sim

#: Two held-out cells, one per robot and task (xArm6 PushCube, Panda PlaceSphere); Definition 1 holds.
TEST_CELLS = [["a4", "e4"], ["a5", "e5"]]
TRAIN_CELLS = [["a4", "e5"], ["a5", "e4"]]
EPISODES = 3


def two_cell_split(tiny: dict[str, Path]) -> None:
    """Replace the ``tiny`` split by one holding out a4:e4 and a5:e5."""
    split = {
        "protocol": "canonical",
        "group": "cross-domain",
        "seed": 0,
        "grid_hash": load_grid(tiny["grid"]).hash(),
        "test": TEST_CELLS,
        "train": TRAIN_CELLS,
    }
    (tiny["splits"] / "canonical" / "cross-domain.yaml").write_text(yaml.safe_dump(split))


def evaluate(tiny: dict[str, Path], method: str, parallel: int, out: Path, extra: list[str]) -> dict:
    """``run --method METHOD`` with ``eval.parallel_envs=PARALLEL`` into ``out``; the cells of eval_cells.json.
    The expert's method file has no ``parallel_envs`` (it always runs one env): PARALLEL must be 1 there."""
    lockstep = [] if method == "expert" else ["--set", f"eval.parallel_envs={parallel}"]
    r = run_cli(*run_args(tiny, method, out), *extra, "--episodes", str(EPISODES), *lockstep)
    assert r.returncode == 0, r.stderr[-3000:]
    run = out / "canonical" / "cross-domain" / method / "seed0"
    saved = json.loads((run / "eval_cells.json").read_text())
    assert saved["parallel_envs"] == parallel
    assert sorted(saved["cells"]) == ["a4:e4", "a5:e5"]
    metrics = json.loads((run / "metrics.json").read_text())
    for key, cell in saved["cells"].items():
        assert [e["seed"] for e in cell["per_episode"]] == [1_000_000 + i for i in range(EPISODES)]
        assert "per_episode" not in metrics["cells"][key]  # the records stay in eval_cells.json
        assert sum(e["success_once"] for e in cell["per_episode"]) == metrics["cells"][key]["successes_once"]
    return saved["cells"]


def episodes(cells: dict) -> dict:
    return {key: cell["per_episode"] for key, cell in cells.items()}


#: The first action of an episode on one env and in a lockstep batch of three: the same observation through the
#: same network, but a batch of 3 rows rounds differently from a batch of 1 (the CPU's matrix kernels depend on
#: the batch size), a few float32 ulps (measured <= 2e-7). A different observation moves it by far more (the
#: stale ``is_grasped`` of a reused PlaceSphere env moved it by 0.05-0.1).
FIRST_ACTION_ATOL = 1e-6


def assert_same_episodes(one: dict, other: dict, exact: bool) -> None:
    assert one.keys() == other.keys()
    for key in one:
        assert len(one[key]) == len(other[key]) == EPISODES
        for a, b in zip(one[key], other[key], strict=True):
            strip = {k: v for k, v in a.items() if k != "first_action"}
            assert strip == {k: v for k, v in b.items() if k != "first_action"}, (key, a, b)  # seed, outcomes, steps
            if exact:
                assert a["first_action"] == b["first_action"], (key, a["seed"])
            else:
                np.testing.assert_allclose(a["first_action"], b["first_action"], rtol=0, atol=FIRST_ACTION_ATOL)


@pytest.mark.slow  # about 50 s on the 2-core machine: a collection, two tiny runs, two expert runs
def test_lockstep_episodes_equal_single_env_episodes(tiny, tmp_path: Path) -> None:
    two_cell_split(tiny)
    collect_tiny(tiny, ",".join(f"{a}:{e}" for a, e in TRAIN_CELLS))
    # The policy: two tiny mlp runs (training is deterministic: the same final losses), evaluated on one env (its
    # episodes one after another) and on three envs stepped in lockstep (one episode each, one batched call).
    one = evaluate(tiny, "mlp", 1, tmp_path / "one", TINY_TRAIN)
    three = evaluate(tiny, "mlp", 3, tmp_path / "three", TINY_TRAIN)
    losses = [
        json.loads((tmp_path / d / "canonical/cross-domain/mlp/seed0/metrics.json").read_text())["final_losses"]
        for d in ("one", "three")
    ]
    assert losses[0] == losses[1]
    assert_same_episodes(episodes(one), episodes(three), exact=False)
    # The expert has no batched call and its method file no parallel_envs: it always runs one env. Two
    # invocations give the same episodes bit for bit (the single-env path is deterministic).
    first = evaluate(tiny, "expert", 1, tmp_path / "one", [])
    again = evaluate(tiny, "expert", 1, tmp_path / "three", [])
    assert_same_episodes(episodes(first), episodes(again), exact=True)
    assert sum(e["success_once"] for eps in episodes(first).values() for e in eps) > 0  # outcomes that could differ


def flat_obs(obs: dict) -> dict:
    from modp_bench.interface import obs_arrays

    return {f"{part}.{key}": v for part, leaves in obs_arrays(obs).items() for key, v in leaves.items()}


@pytest.mark.parametrize(("agent", "env"), [("a5", "e5"), ("a1", "e5"), ("a4", "e4")])
def test_a_reused_env_starts_an_episode_as_a_fresh_env_does(grid, agent: str, env: str) -> None:
    """The harness runs a cell's episodes one after another on the same envs; an episode's first observation must
    not depend on that. On PlaceSphere the reset observation's ``is_grasped`` used to be the previous episode's
    last contact state: here the expert's episode ends holding the sphere."""
    from modp_bench.experts import expert_for
    from modp_bench.grid.make import make_cell_env

    used, fresh = make_cell_env(grid, agent, env), make_cell_env(grid, agent, env)
    try:
        expert = expert_for(grid, agent, env)
        obs, _ = used.reset(seed=1_000_000)
        expert.reset(used, 1_000_000)
        for step in range(1, 101):
            obs, _, _, _, info = used.step(expert.act(used, obs))
            if bool(info.get("is_obj_grasped", False)) or (env != "e5" and step >= 40):
                break
        if env == "e5":
            assert bool(info["is_obj_grasped"]) and float(obs["extra"]["is_grasped"]) == 1.0  # it ends grasping
        for seed in (1_000_001, 1_000_002):
            again, want = flat_obs(used.reset(seed=seed)[0]), flat_obs(fresh.reset(seed=seed)[0])
            assert again.keys() == want.keys()
            for key, value in want.items():
                assert np.array_equal(again[key], value), (seed, key, again[key], value)
    finally:
        used.close()
        fresh.close()
