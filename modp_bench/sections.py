"""Typed ``eval:`` and ``data:`` sections of a resolved method config (``train:`` is
:class:`modp_bench.train.TrainConfig`, ``model:`` the policy's registered dataclass).

One loader for both: unknown keys and wrong types are a BenchError naming the method file and the key, before
anything is written (docs/training.md, "Method files").
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, TypeVar

from .errors import BenchError
from .seeds import SEED_SETS

T = TypeVar("T")


def value_has_type(value: Any, want: type) -> bool:
    """``value`` fits a field whose default has type ``want``: an int is a float, a bool is not an int."""
    if want is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    return isinstance(value, want) and not (want is int and isinstance(value, bool))


def typed_section(cls: type[T], raw: Any, file: Path | str | None, section: str) -> T:
    """``cls(**raw)`` with every key known and typed as the field's default (an int is a float, a bool is not an
    int), then ``check`` for ranges."""
    if raw is None:
        raw = {}
    if not isinstance(raw, dict):
        raise BenchError(f"expected a mapping, got {type(raw).__name__}", file, section)
    defaults = cls()
    known = [f.name for f in fields(cls)]
    for key, value in raw.items():
        if key not in known:
            raise BenchError(f"unknown key (known: {', '.join(known)})", file, f"{section}.{key}")
        want = type(getattr(defaults, key))
        if not value_has_type(value, want):
            raise BenchError(f"expected {want.__name__}, got {value!r}", file, f"{section}.{key}")
    out = cls(**raw)
    out.check(file)  # type: ignore[attr-defined]
    return out


@dataclass
class EvalConfig:
    """``eval:``: how the held-out cells are evaluated (docs/training.md, "Evaluation")."""

    episodes: int = 30
    seeds: str = "evaluation"  # evaluation | selection (modp_bench/seeds.py)
    stop_at_success: bool = False
    parallel_envs: int = 1  # envs of a cell stepped in lockstep (policies; the experts run one)
    cells: str = "all"  # or a subset of the split's test cells, e.g. a4:e5
    chunk_execution: str = "first"  # first | ensemble: how a policy's action chunks are executed (evaluate.py)
    ensemble_decay: float = 0.01  # ACT's weight decay of the temporal ensemble (< 0: the newest weighs most)

    def check(self, file: Path | str | None) -> None:
        from .evaluate import CHUNK_EXECUTION

        if self.chunk_execution not in CHUNK_EXECUTION:
            raise BenchError(f"expected one of {', '.join(CHUNK_EXECUTION)}", file, "eval.chunk_execution")
        if not math.isfinite(self.ensemble_decay):
            raise BenchError("must be a finite number", file, "eval.ensemble_decay")
        if self.episodes < 1:
            raise BenchError("must be at least 1", file, "eval.episodes")
        if self.seeds not in SEED_SETS:
            raise BenchError(f"expected one of {', '.join(SEED_SETS)}", file, "eval.seeds")
        if self.parallel_envs < 1:
            raise BenchError("must be at least 1", file, "eval.parallel_envs")


@dataclass
class DataConfig:
    """``data:``: how the demonstrations are used."""

    val_episodes: int = 2  # held out per training cell for the validation loss

    def check(self, file: Path | str | None) -> None:
        if self.val_episodes < 0:
            raise BenchError("must be non-negative", file, "data.val_episodes")
