"""The training loop shared by every method (HPT, MoDP and its ablations, the MetaWorld suite).

AdamW with a linear warm-up and a cosine decay to a floor (HPT's recipe), weight decay on weight matrices,
gradient-norm clipping, balanced multi-cell batches (:class:`~modp_bench.data.dataset.ChunkDataset`).

Policy contract (docs/architecture.md, "Policies"): ``compute_loss(batches) -> (loss, logs)``; optional hooks
``prepare(dataset)`` (fresh runs only, before the optimiser is built; it must not change the set of trainable
parameters, and whatever it computes must live in the state dict, which a resumed run restores) and
``after_step(step)`` (after every optimiser step). ``prepare`` gets the :class:`ChunkDataset` itself; randomness
it needs should come from the global torch RNG (seeded by the run, checkpointed) so runs stay reproducible.

Resumption: ``checkpoint.pt`` holds the model, optimiser, scheduler, every RNG state (torch, the data
generator, numpy, python) and the step. It is written every ``ckpt_every`` steps and at the end, atomically,
and holds only tensors / dicts / lists / numbers / strings, so it loads with ``torch.load(weights_only=True)``.
A run killed at any point and rerun continues from the last checkpoint and, on CPU with the same seed, ends in
exactly the state of an uninterrupted run (the rows of ``train_log.csv`` past the checkpoint are dropped and
recomputed).

Non-finite values: the loop stops at the first step whose training loss or gradient norm is NaN or infinite
(before that step's optimiser update, so no checkpoint ever holds NaN weights), or whose validation loss is,
with one BenchError line naming the step and the likely causes; ``failed.json`` in the run folder records it
(the last checkpoint stays, no metrics.json is written, nothing is evaluated).
"""

from __future__ import annotations

import csv
import json
import math
import os
import random
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from .checkpoint import CHECKPOINT, CHECKPOINT_FORMAT, load_checkpoint, save_checkpoint
from .config import TrainConfig
from .data.dataset import ChunkDataset, to_device
from .errors import BenchError
from .run_folder import FAILED  # written when training stops on a non-finite loss (removed when a rerun trains)

TRAIN_LOG = "train_log.csv"
#: What usually makes a loss or a gradient NaN / inf, as the error line and failed.json say.
NON_FINITE_CAUSES = (
    "train.lr too high",
    "a policy whose output is NaN or inf",
    "bad normalisation (a NaN, inf or constant feature in the demonstrations)",
)
#: Test hook: SIGKILL the process right after this optimiser step (simulates a crash).
DIE_ENV = "MODP_BENCH_DIE_AT_STEP"


@dataclass
class TrainResult:
    steps: int
    train_s: float
    samples_per_s: float
    final: dict[str, float] = field(default_factory=dict)
    resumed_from: int | None = None


def lr_factor(step: int, cfg: TrainConfig) -> float:
    """Multiplier of ``cfg.lr`` at optimiser step ``step`` (0-based): linear warm-up over ``warmup_steps``, then
    cosine from ``lr`` down to ``lr_floor`` at the last step."""
    if cfg.warmup_steps > 0 and step < cfg.warmup_steps:
        return (step + 1) / cfg.warmup_steps
    span = max(1, cfg.steps - cfg.warmup_steps)
    progress = min(1.0, (step - cfg.warmup_steps) / span)
    floor = cfg.lr_floor / cfg.lr
    return floor + (1.0 - floor) * 0.5 * (1.0 + math.cos(math.pi * progress))


def build_optimizer(policy: torch.nn.Module, cfg: TrainConfig) -> torch.optim.AdamW:
    """AdamW; weight decay on weight matrices only (not biases, norms, latent tokens of one row)."""
    decay, no_decay = [], []
    for p in policy.parameters():
        if p.requires_grad:
            (decay if p.ndim >= 2 else no_decay).append(p)
    if not decay and not no_decay:
        raise BenchError("the policy has no trainable parameters", None, "--freeze-trunk")
    groups = [{"params": decay, "weight_decay": cfg.weight_decay}, {"params": no_decay, "weight_decay": 0.0}]
    return torch.optim.AdamW([g for g in groups if g["params"]], lr=cfg.lr)


# -- RNG state (weights_only-safe) ---------------------------------------------------------------------------
def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def rng_state(generator: torch.Generator) -> dict[str, Any]:
    np_state = np.random.get_state()
    py_state = random.getstate()
    state = {
        "torch": torch.get_rng_state(),
        "data": generator.get_state(),
        "numpy": {
            "keys": torch.from_numpy(np_state[1].astype(np.int64)),
            "pos": int(np_state[2]),
            "has_gauss": int(np_state[3]),
            "cached_gaussian": float(np_state[4]),
        },
        "python": {"version": py_state[0], "state": list(py_state[1]), "gauss": py_state[2]},
    }
    if torch.cuda.is_available():
        state["cuda"] = [s for s in torch.cuda.get_rng_state_all()]
    return state


def set_rng_state(state: dict[str, Any], generator: torch.Generator) -> None:
    torch.set_rng_state(state["torch"])
    generator.set_state(state["data"])
    n = state["numpy"]
    np.random.set_state(
        ("MT19937", n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["cached_gaussian"])
    )
    p = state["python"]
    random.setstate((p["version"], tuple(p["state"]), p["gauss"]))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


# -- the log --------------------------------------------------------------------------------------------------
class TrainLog:
    """``train_log.csv``: one row every ``log_every`` steps (and at the end); ``val_loss`` every ``val_every``."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.fieldnames: list[str] | None = None
        self.rows: list[dict[str, Any]] = []

    def truncate_after(self, step: int) -> None:
        """Keep the rows up to ``step`` (a resumed run recomputes the rest)."""
        if not self.path.exists():
            return
        with self.path.open(newline="") as f:
            reader = csv.DictReader(f)
            self.fieldnames = list(reader.fieldnames or []) or None
            self.rows = [r for r in reader if r.get("step", "").isdigit() and int(r["step"]) <= step]
        self._rewrite()

    def _rewrite(self) -> None:
        if self.fieldnames is None:
            self.path.unlink(missing_ok=True)
            return
        tmp = self.path.with_name(self.path.name + ".tmp")
        with tmp.open("w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=self.fieldnames, extrasaction="ignore")
            w.writeheader()
            w.writerows(self.rows)
        os.replace(tmp, self.path)

    def append(self, row: dict[str, Any]) -> None:
        if self.fieldnames is None:
            self.fieldnames = list(row)
            self._rewrite()
        with self.path.open("a", newline="") as f:
            csv.DictWriter(f, fieldnames=self.fieldnames, extrasaction="ignore").writerow(row)
            f.flush()


# -- the loop -------------------------------------------------------------------------------------------------
def stop_non_finite(run_dir: Path, step: int, what: str, value: float, lr: float) -> BenchError:
    """Record in ``run_dir/failed.json`` that training stopped at ``step`` on a non-finite ``what`` and return
    the BenchError to raise (one line: the step, the value, the likely causes)."""
    record = {
        "failed": True,
        "step": step,
        "reason": f"non-finite {what}",
        "value": str(value),
        "lr": lr,
        "likely_causes": list(NON_FINITE_CAUSES),
        "time": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }
    tmp = run_dir / (FAILED + ".tmp")
    tmp.write_text(json.dumps(record, indent=1) + "\n")
    os.replace(tmp, run_dir / FAILED)
    (run_dir / (CHECKPOINT + ".tmp")).unlink(missing_ok=True)
    return BenchError(
        f"the {what} is {value} at step {step} (lr {lr:.3g}): training stopped, nothing evaluated; likely causes: "
        f"{'; '.join(NON_FINITE_CAUSES)} (recorded in {FAILED}; the last checkpoint is kept)",
        run_dir,
        f"step {step}",
    )


@torch.no_grad()
def validation_loss(policy: torch.nn.Module, batches: list[dict]) -> float | None:
    if not batches:
        return None
    was_training = policy.training
    policy.eval()
    try:
        loss, _ = policy.compute_loss(batches)
    finally:
        policy.train(was_training)
    return float(loss)


def train(
    policy: torch.nn.Module,
    dataset: ChunkDataset,
    cfg: TrainConfig,
    run_dir: str | Path,
    *,
    device: str | torch.device = "cpu",
    extra_state: dict[str, Any] | None = None,
    progress: bool = True,
    description: str = "train",
    console: Console | None = None,
    on_log: Callable[[dict[str, Any]], None] | None = None,
) -> TrainResult:
    """Train ``policy`` on ``dataset`` for ``cfg.steps`` optimiser steps, resuming ``run_dir/checkpoint.pt``.

    ``extra_state`` (weights_only-safe) is stored in the checkpoint for the caller (e.g. the model config and
    dims needed to rebuild the policy). The policy is left on ``device`` in the trained state; if the
    checkpoint is already complete nothing is trained and the saved state is loaded.
    """
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    ckpt_path = run_dir / CHECKPOINT
    device = torch.device(device)
    die_at = int(os.environ.get(DIE_ENV, "0") or 0)

    seed_everything(cfg.seed)
    generator = torch.Generator().manual_seed(cfg.seed)
    policy.to(device)
    if hasattr(policy, "prepare") and not ckpt_path.exists():
        prep = policy.prepare(dataset)
        if prep and console is not None and progress:
            console.print("prepare: " + ", ".join(f"{k} {v:.4g}" for k, v in prep.items()))
    optimizer = build_optimizer(policy, cfg)
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda s: lr_factor(s, cfg))

    step, prev_train_s, prev_samples, resumed_from = 0, 0.0, 0, None
    final: dict[str, float] = {}
    if ckpt_path.exists():
        ckpt = load_checkpoint(ckpt_path, device)
        if ckpt.get("format") != CHECKPOINT_FORMAT:
            raise BenchError(f"not a modp-bench training checkpoint (format {ckpt.get('format')!r})", ckpt_path)
        try:
            policy.load_state_dict(ckpt["model"])
        except RuntimeError as exc:
            raise BenchError(f"checkpoint does not match the model ({str(exc).splitlines()[0]})", ckpt_path) from None
        optimizer.load_state_dict(ckpt["optimizer"])
        scheduler.load_state_dict(ckpt["scheduler"])
        set_rng_state(ckpt["rng"], generator)
        step, prev_train_s, prev_samples = int(ckpt["step"]), float(ckpt["train_s"]), int(ckpt["samples"])
        final = dict(ckpt.get("final") or {})
        resumed_from = step
    log = TrainLog(run_dir / TRAIN_LOG)
    log.truncate_after(step)
    if step >= cfg.steps:
        policy.eval()
        train_s = prev_train_s
        return TrainResult(step, train_s, prev_samples / max(train_s, 1e-9), final, resumed_from)

    (run_dir / FAILED).unlink(missing_ok=True)  # this attempt trains again: a failure of an earlier one is old
    val = to_device(dataset.val_batches(), device)
    per_cell = dataset.per_cell(cfg.batch_size, cfg.batch_per_cell)
    samples_per_step = per_cell * len(dataset.cells)
    trainable = [p for p in policy.parameters() if p.requires_grad]
    hook = getattr(policy, "after_step", None)

    def checkpoint(at: int, train_s: float, samples: int) -> None:
        save_checkpoint(
            {
                "format": CHECKPOINT_FORMAT,
                "step": at,
                "model": policy.state_dict(),
                "optimizer": optimizer.state_dict(),
                "scheduler": scheduler.state_dict(),
                "rng": rng_state(generator),
                "normalizers": dataset.normalizers.state_dict(),
                "train_config": cfg.to_dict(),
                "train_s": train_s,
                "samples": samples,
                "final": final,
                "extra": extra_state or {},
            },
            ckpt_path,
        )

    policy.train()
    t_start = time.perf_counter()
    window_t, window_samples = t_start, 0
    bar = Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[info]}"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=console,
        disable=not progress,
    )
    with bar:
        task = bar.add_task(description, total=cfg.steps, completed=step, info="")
        while step < cfg.steps:
            batches = to_device(dataset.sample(cfg.batch_size, generator, cfg.batch_per_cell), device)
            lr = optimizer.param_groups[0]["lr"]
            loss, logs = policy.compute_loss(batches)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            grad_norm = float(torch.nn.utils.clip_grad_norm_(trainable, cfg.grad_clip))
            loss_value = float(loss.detach())
            if not math.isfinite(loss_value):  # before the update: the weights and checkpoints stay finite
                raise stop_non_finite(run_dir, step + 1, "training loss", loss_value, lr)
            if not math.isfinite(grad_norm):
                raise stop_non_finite(run_dir, step + 1, "gradient norm", grad_norm, lr)
            optimizer.step()
            scheduler.step()
            step += 1
            if hook is not None:
                hook(step)
            window_samples += samples_per_step
            last = step == cfg.steps
            if step % cfg.log_every == 0 or last:
                now = time.perf_counter()
                row: dict[str, Any] = {"step": step, "lr": lr, **logs, "grad_norm": grad_norm, "val_loss": ""}
                if step % cfg.val_every == 0 or last:
                    vl = validation_loss(policy, val)
                    if vl is not None and not math.isfinite(vl):
                        raise stop_non_finite(run_dir, step, "validation loss", vl, lr)
                    row["val_loss"] = "" if vl is None else vl
                row["samples_per_s"] = round(window_samples / max(now - window_t, 1e-9), 1)
                window_t, window_samples = now, 0
                log.append(row)
                if on_log is not None:
                    on_log(row)
                info = f"loss {logs.get('loss', float(loss.detach())):.4f}"
                if row["val_loss"] != "":
                    info += f"  val {row['val_loss']:.4f}"
                bar.update(task, info=info)
                if last:
                    final = {
                        k: float(v)
                        for k, v in row.items()
                        if isinstance(v, (int, float)) and k not in ("step", "samples_per_s")
                    }
            bar.update(task, completed=step)
            if step % cfg.ckpt_every == 0 or last:
                elapsed = prev_train_s + time.perf_counter() - t_start
                checkpoint(step, elapsed, prev_samples + (step - (resumed_from or 0)) * samples_per_step)
            if die_at and step == die_at:
                os.kill(os.getpid(), signal.SIGKILL)
    train_s = prev_train_s + time.perf_counter() - t_start
    samples = prev_samples + (step - (resumed_from or 0)) * samples_per_step
    policy.eval()
    return TrainResult(step, train_s, samples / max(train_s, 1e-9), final, resumed_from)
