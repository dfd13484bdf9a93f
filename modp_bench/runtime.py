"""Process-wide runtime setup: where ManiSkill finds its assets, headless defaults.

Call :func:`configure` before importing ``mani_skill``. Order of precedence for assets
(see README): ``MS_ASSET_DIR`` if set; else the project-local copy ``<repo>/.maniskill`` made by
``scripts/setup.sh`` from ``../shared/maniskill_assets`` (or that folder itself);
else ManiSkill downloads what it needs itself.
"""

from __future__ import annotations

import gc
import os
import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

REPO_ROOT = Path(__file__).resolve().parents[1]
PACKAGE_ROOT = Path(__file__).resolve().parent


def configure() -> None:
    """Set the environment variables ManiSkill reads at import time (idempotent)."""
    if "MS_ASSET_DIR" not in os.environ:
        # The project-local copy made by scripts/setup.sh; a checkout beside ../shared reads that directly.
        for candidate in (REPO_ROOT / ".maniskill", REPO_ROOT.parent / "shared" / "maniskill_assets"):
            if (candidate / "data").is_dir():
                os.environ["MS_ASSET_DIR"] = str(candidate)
                break
    os.environ.setdefault("MS_SKIP_ASSET_DOWNLOAD_PROMPT", "1")
    # Our policies and experts are single-threaded per env; keep torch from oversubscribing 2 cores.
    try:
        os.environ.setdefault("OMP_NUM_THREADS", str(threads()))
    except ValueError:
        pass  # a bad MODP_THREADS: the CLI refuses it in one line before any command runs (cli.main_options)


def threads() -> int:
    """``MODP_THREADS`` (a positive integer; default 2), the torch / OpenMP threads of one process; a
    ``ValueError`` naming the variable otherwise."""
    text = os.environ.get("MODP_THREADS", "2")
    try:
        n = int(text)
    except ValueError:
        n = 0
    if n < 1:
        raise ValueError(f"MODP_THREADS: must be a positive integer, got {text!r}")
    return n


def asset_dir() -> Path:
    """The ManiSkill asset root in use (after :func:`configure`)."""
    configure()
    return Path(os.environ.get("MS_ASSET_DIR", Path.home() / ".maniskill"))


@contextmanager
def objects_frozen_for_gc() -> Iterator[None]:
    """Exempt the objects alive now (the imported torch / SAPIEN / ManiSkill modules, ~3 x 10^5 of them) from
    garbage collection while the block runs. ManiSkill's env build and close each call ``gc.collect()`` (to free
    the previous scene) and the interpreter's own full collections walk every tracked object; with them frozen
    (``gc.freeze``) a collection only walks what the block created (~0.1 s less per ``gc.collect``, ~20 % of an
    evaluation's time). Objects made inside the block (scenes, buffers) are collected as before."""
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()


@contextmanager
def forward_sigterm(pool: Any, console: Any, command: str) -> Iterator[None]:
    """While ``pool`` (a ``ProcessPoolExecutor``) runs: SIGTERM to this process is sent on to each of its workers
    (which stop at once; what they leave is the command's resumable state), one line says so, and this process
    exits with status 143 (the pool's shutdown reaps the workers). Without it a ``kill -TERM`` of the parent
    leaves its workers running their cells to the end. Main thread only (elsewhere a no-op)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def forward(signum: int, _frame: Any) -> None:
        workers = list((getattr(pool, "_processes", None) or {}).values())
        for proc in workers:
            try:
                os.kill(proc.pid, signal.SIGTERM)
            except (ProcessLookupError, TypeError):
                pass
        console.print(
            f"{command}: SIGTERM, sent on to {len(workers)} worker(s); rerun the same command to resume", markup=False
        )
        raise SystemExit(128 + signum)

    previous = signal.signal(signal.SIGTERM, forward)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)
