"""Checkpoint files of a run folder (``checkpoint.pt``): read as plain tensors only, written atomically."""

from __future__ import annotations

import os
import pickle
from pathlib import Path
from typing import Any

import torch

from .errors import BenchError

CHECKPOINT = "checkpoint.pt"
CHECKPOINT_FORMAT = "modp-bench-checkpoint-v1"


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """``torch.load(weights_only=True)``: a checkpoint from someone else is data, never code."""
    path = Path(path)
    try:
        ckpt = torch.load(path, map_location=map_location, weights_only=True)
    except FileNotFoundError:
        raise BenchError("checkpoint not found", path) from None
    except pickle.UnpicklingError as exc:
        # torch's text suggests weights_only=False, i.e. running the file's code: keep only its diagnosis
        text = str(exc)
        tail = text.split("WeightsUnpickler error:", 1)[1] if "WeightsUnpickler error:" in text else ""
        why = next((ln.strip() for ln in tail.splitlines() if ln.strip()), "")
        detail = f" ({why})" if why else ""
        raise BenchError(f"not a plain-tensor checkpoint{detail}; refused", path) from None
    except Exception as exc:  # noqa: BLE001 - any other failure is a bad file, reported in one line
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
        raise BenchError(f"not a loadable checkpoint ({type(exc).__name__}: {first})", path) from None
    if not isinstance(ckpt, dict):
        raise BenchError("checkpoint is not a mapping", path)
    return ckpt


def save_checkpoint(obj: dict[str, Any], path: Path) -> None:
    """Write atomically: a kill during the write leaves the previous checkpoint intact."""
    tmp = path.with_name(path.name + ".tmp")
    try:
        torch.save(obj, tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)  # a full disk or a signal mid-write leaves no half checkpoint behind
        raise
