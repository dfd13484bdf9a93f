"""Plain helpers shared by the test files (fixtures live in conftest.py): the real CLI in a fresh interpreter, the
options of a tiny training run and the command lines on the ``tiny`` sub-grid."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from modp_bench.train import DIE_ENV

#: MoDP at the tiny budget: a short AEPD warm-up, masks from one batch, Eq. 12 every two steps.
MODP_TINY = [
    "--set", "modp.aepd_warmup_steps=2",
    "--set", "modp.sensitivity_batches=1",
    "--set", "modp.prepare_batch_size=12",
    "--set", "modp.mask_update_every=2",
]  # fmt: skip

#: ``modp-bench run`` options for a tiny run: six optimiser steps (checkpoints at steps 3 and 6) on small batches,
#: one validation episode per cell, two evaluation episodes.
TINY_TRAIN = [
    "--steps", "6",
    "--episodes", "2",
    "--set", "train.batch_size=12",
    "--set", "train.batch_per_cell=4",
    "--set", "train.warmup_steps=2",
    "--set", "train.log_every=2",
    "--set", "train.val_every=2",
    "--set", "train.ckpt_every=3",
    "--set", "data.val_episodes=1",
]  # fmt: skip


def run_cli(*args: str, die_at: int | None = None, cwd: Path | None = None) -> subprocess.CompletedProcess:
    """``modp-bench ARGS`` as ``python -m modp_bench`` (the command line ``modp-bench sweep`` runs), one thread.

    ``die_at``: the training loop SIGKILLs its own process after that step (``modp_bench.train.DIE_ENV``)."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MODP_THREADS": "1"}  # a sweep passes MODP_THREADS on
    env.pop(DIE_ENV, None)
    if die_at is not None:
        env[DIE_ENV] = str(die_at)
    cmd = [sys.executable, "-m", "modp_bench", *map(str, args)]
    return subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=900)


def run_args(tiny: dict[str, Path], method: str = "hpt", out: Path | None = None) -> list[str]:
    """``run --method METHOD`` on the ``tiny`` fixture's sub-grid and split (its cross-domain group), on the CPU."""
    return [
        "run", "--method", method, "--group", "cross-domain", "--grid", str(tiny["grid"]),
        "--splits", str(tiny["splits"]), "--demos", str(tiny["demos"]), "--out", str(out or tiny["out"]),
        "--device", "cpu",
    ]  # fmt: skip


def collect_tiny(tiny: dict[str, Path], cells: str) -> None:
    """Two expert demonstrations per cell of ``cells`` (``a4:e4,...``) into ``tiny["demos"]``."""
    r = run_cli(
        "collect", "--cells", cells, "--episodes", "2", "--out", str(tiny["demos"]), "--grid", str(tiny["grid"])
    )
    assert r.returncode == 0, r.stderr[-2000:]


def stable(metrics: dict) -> dict:
    """metrics.json without what may differ between a run killed and resumed and one that was not."""
    return {k: v for k, v in metrics.items() if k not in ("timing", "provenance")}


def make_tiny(tmp_path: Path) -> dict[str, Path]:
    """A 2x2 grid (xarm6, panda x PushCube, PlaceSphere) and a canonical cross-domain split holding out a5:e5
    (Definition 1 holds); ``demos`` and ``out`` are where the test's demonstrations and runs go."""
    import yaml

    from modp_bench.grid.config import DEFAULT_GRID, load_grid

    raw = yaml.safe_load(DEFAULT_GRID.read_text())
    raw["agents"] = {k: v for k, v in raw["agents"].items() if k in ("a4", "a5")}
    raw["envs"] = {k: v for k, v in raw["envs"].items() if k in ("e4", "e5")}
    grid_path = tmp_path / "grid.yaml"
    grid_path.write_text(yaml.safe_dump(raw, sort_keys=False))
    split = {
        "protocol": "canonical",
        "group": "cross-domain",
        "seed": 0,
        "grid_hash": load_grid(grid_path).hash(),
        "test": [["a5", "e5"]],
        "train": [["a4", "e4"], ["a4", "e5"], ["a5", "e4"]],
    }
    (tmp_path / "splits" / "canonical").mkdir(parents=True)
    (tmp_path / "splits" / "canonical" / "cross-domain.yaml").write_text(yaml.safe_dump(split))
    return {"grid": grid_path, "splits": tmp_path / "splits", "demos": tmp_path / "demos", "out": tmp_path / "runs"}


def Ep(agent_obs, env_obs, actions, seed: int = 0, success: bool = True):  # noqa: N802 - reads as the record it builds
    """A demonstration (:class:`modp_bench.data.store.Episode`) built by hand, successful by default."""
    from modp_bench.data.store import Episode

    return Episode(agent_obs=agent_obs, env_obs=env_obs, actions=actions, seed=seed, success=success)
