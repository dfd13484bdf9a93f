"""The training loop and the chunk dataset on synthetic episodes (no simulator): balanced batches, chunking,
schedule, weights-only checkpoints, and resume equivalence after a SIGKILL."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import textwrap
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import torch

from modp_bench.data.dataset import ChunkDataset, chunk_episode
from modp_bench.models.hpt import HPTPolicy, ModelConfig
from modp_bench.train import CHECKPOINT, DIE_ENV, TrainConfig, load_checkpoint, lr_factor, train

DIMS = {"a4": (31, 7), "a5": (25, 7)}
ENV_DIMS = {"e4": 10, "e5": 14}


@dataclass
class Ep:  # the documented Episode (docs/architecture.md, "Trajectory store")
    agent_obs: np.ndarray
    env_obs: np.ndarray
    actions: np.ndarray
    seed: int
    success: bool = True


def synthetic(n_eps: dict[tuple[str, str], int], seed: int = 0) -> dict[tuple[str, str], list[Ep]]:
    """Episodes whose actions are a fixed linear function of the observation (learnable)."""
    rng = np.random.default_rng(seed)
    out = {}
    for (a, e), n in n_eps.items():
        da, na = DIMS[a]
        de = ENV_DIMS[e]
        w = rng.normal(size=(da + de, na)) / np.sqrt(da + de)
        eps = []
        for i in range(n):
            t = int(rng.integers(5, 12))
            ao, eo = rng.normal(size=(t, da)), rng.normal(size=(t, de))
            eps.append(Ep(ao, eo, np.tanh(np.concatenate([ao, eo], 1) @ w), seed=i))
        out[(a, e)] = eps
    return out


def test_chunking_and_valid_mask() -> None:
    acts = np.arange(5 * 2, dtype=np.float32).reshape(5, 2)
    chunks, valid = chunk_episode(acts, 3)
    assert chunks.shape == (5, 3, 2) and valid.shape == (5, 3)
    assert np.array_equal(chunks[1], acts[1:4])
    assert valid[2].all() and valid[3].tolist() == [True, True, False] and valid[4].tolist() == [True, False, False]
    assert np.array_equal(chunks[4, 2], acts[4])  # padded with the last action


def test_balanced_batches_and_validation_holdout() -> None:
    eps = synthetic({("a4", "e4"): 6, ("a4", "e5"): 2, ("a5", "e4"): 9})
    ds = ChunkDataset(eps, horizon=4, val_episodes=2)
    assert ds.cells == [("a4", "e4"), ("a4", "e5"), ("a5", "e4")]
    assert [e.seed for e in ds.val_episodes[("a4", "e4")]] == [4, 5]
    assert len(ds.val_episodes[("a4", "e5")]) == 1  # at least one episode stays in training
    g = torch.Generator().manual_seed(0)
    batches = ds.sample(30, g)
    assert [(b["agent"], b["env"]) for b in batches] == ds.cells
    assert all(b["agent_obs"].shape[0] == 10 for b in batches)  # 30 // 3 cells
    b = batches[2]
    assert b["actions"].shape == (10, 4, 7) and b["valid"].dtype == torch.bool
    assert b["actions"].abs().max() <= 1.0 + 1e-6
    # normalisers come from the training episodes only: validation data is not used to fit them
    train_only = ChunkDataset({c: ds.train_episodes[c] for c in ds.cells}, horizon=4, val_episodes=0)
    assert train_only.normalizers == ds.normalizers
    # the same generator state gives the same batch
    g1, g2 = torch.Generator().manual_seed(3), torch.Generator().manual_seed(3)
    assert all(
        torch.equal(x["actions"], y["actions"]) for x, y in zip(ds.sample(30, g1), ds.sample(30, g2), strict=True)
    )


def test_lr_schedule_warmup_cosine_floor() -> None:
    cfg = TrainConfig(steps=100, warmup_steps=10, lr=1e-3, lr_floor=1e-5)
    f = [lr_factor(s, cfg) for s in range(100)]
    assert f[0] == pytest.approx(0.1) and f[9] == pytest.approx(1.0)
    assert all(a >= b for a, b in zip(f[10:], f[11:], strict=False))  # monotone cosine decay
    assert lr_factor(100, cfg) == pytest.approx(1e-2)  # floor / lr at the end


def test_train_config_rejects_unknown_and_bad_values() -> None:
    from modp_bench.errors import BenchError

    with pytest.raises(BenchError, match="train.stepz: unknown key"):
        TrainConfig.from_dict({"stepz": 3})
    with pytest.raises(BenchError, match="train.steps"):
        TrainConfig.from_dict({"steps": 0})
    for key, value in (("lr", float("nan")), ("lr", float("inf")), ("weight_decay", float("nan")), ("grad_clip", -1)):
        with pytest.raises(BenchError, match=f"train.{key}: must be"):
            TrainConfig.from_dict({key: value})
    with pytest.raises(BenchError, match="train.lr_floor"):
        TrainConfig.from_dict({"lr": 1e-4, "lr_floor": 1e-3})


def _policy(ds: ChunkDataset) -> HPTPolicy:
    torch.manual_seed(0)
    return HPTPolicy(ModelConfig(d_model=32, n_blocks=1, n_heads=4, n_latents=2, horizon=4), *ds.dims())


def test_training_reduces_loss_and_checkpoint_is_weights_only(tmp_path: Path) -> None:
    ds = ChunkDataset(synthetic({("a4", "e4"): 6, ("a5", "e5"): 6}), horizon=4, val_episodes=1)
    policy = _policy(ds)
    cfg = TrainConfig(steps=60, batch_size=32, lr=3e-3, warmup_steps=5, log_every=10, val_every=30, ckpt_every=25)
    res = train(policy, ds, cfg, tmp_path, progress=False, extra_state={"note": "x"})
    rows = list(csv.DictReader((tmp_path / "train_log.csv").open()))
    assert [int(r["step"]) for r in rows] == [10, 20, 30, 40, 50, 60]
    assert float(rows[-1]["loss"]) < 0.6 * float(rows[0]["loss"])
    assert rows[2]["val_loss"] != "" and rows[0]["val_loss"] == ""
    assert res.steps == 60 and res.final["loss"] == pytest.approx(float(rows[-1]["loss"]))
    ckpt = load_checkpoint(tmp_path / CHECKPOINT)  # torch.load(weights_only=True)
    assert ckpt["step"] == 60 and ckpt["extra"] == {"note": "x"}
    # rerunning a finished run trains nothing and restores the trained weights
    fresh = _policy(ds)
    again = train(fresh, ds, cfg, tmp_path, progress=False)
    assert again.steps == 60 and again.final == res.final
    assert all(
        torch.equal(a, b) for a, b in zip(fresh.state_dict().values(), policy.state_dict().values(), strict=True)
    )


def test_frozen_parameters_stay_fixed(tmp_path: Path) -> None:
    ds = ChunkDataset(synthetic({("a4", "e4"): 4}), horizon=4, val_episodes=1)
    policy = _policy(ds)
    for p in policy.trunk.parameters():
        p.requires_grad_(False)
    before = {k: v.clone() for k, v in policy.trunk.state_dict().items()}
    train(policy, ds, TrainConfig(steps=5, batch_size=8, warmup_steps=1), tmp_path, progress=False)
    assert all(torch.equal(before[k], v) for k, v in policy.trunk.state_dict().items())


SCRIPT = textwrap.dedent(
    """
    import json, sys
    sys.path.insert(0, {tests!r})
    from test_train import ChunkDataset, TrainConfig, _policy, synthetic, train
    ds = ChunkDataset(synthetic({{("a4", "e4"): 5, ("a5", "e5"): 5, ("a5", "e4"): 3}}), horizon=4, val_episodes=1)
    cfg = TrainConfig(steps=23, batch_size=24, lr=3e-3, warmup_steps=4, log_every=2, val_every=4, ckpt_every=5)
    res = train(_policy(ds), ds, cfg, sys.argv[1], progress=False)
    print(json.dumps({{"final": res.final, "resumed_from": res.resumed_from}}))
    """
)


def _run(script: Path, run_dir: Path, die_at: int | None = None) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    env.pop(DIE_ENV, None)
    if die_at is not None:
        env[DIE_ENV] = str(die_at)
    return subprocess.run([sys.executable, str(script), str(run_dir)], env=env, capture_output=True, text=True)


def test_resume_after_sigkill_matches_uninterrupted_run(tmp_path: Path) -> None:
    script = tmp_path / "job.py"
    script.write_text(SCRIPT.format(tests=str(Path(__file__).parent)))
    a = _run(script, tmp_path / "A")
    assert a.returncode == 0, a.stderr
    killed = _run(script, tmp_path / "B", die_at=13)  # last checkpoint at step 10
    assert killed.returncode == -signal.SIGKILL
    assert load_checkpoint(tmp_path / "B" / CHECKPOINT)["step"] == 10
    b = _run(script, tmp_path / "B")
    assert b.returncode == 0, b.stderr
    ra, rb = json.loads(a.stdout.splitlines()[-1]), json.loads(b.stdout.splitlines()[-1])
    assert rb["resumed_from"] == 10 and ra["resumed_from"] is None
    assert ra["final"] == rb["final"]  # exact: losses, val loss, grad norm, lr

    def rows(d: Path) -> list[dict]:
        return [
            {k: v for k, v in r.items() if k != "samples_per_s"} for r in csv.DictReader((d / "train_log.csv").open())
        ]

    assert rows(tmp_path / "A") == rows(tmp_path / "B")  # rows past the checkpoint were dropped and redone
    sa = load_checkpoint(tmp_path / "A" / CHECKPOINT)["model"]
    sb = load_checkpoint(tmp_path / "B" / CHECKPOINT)["model"]
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
