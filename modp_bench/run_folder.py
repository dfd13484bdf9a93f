"""A run folder (docs/architecture.md, "Run folders"): ``config.yaml`` (the resolved config) written first,
``metrics.json`` (``"complete": true``) written last and atomically; a folder holding another config is never
overwritten. Used by both suites' ``run``, ``sweep``, ``report``, the benchmarks and scripts/run_costs.py.

While a run writes its folder it holds :func:`lock_run_dir` (``fcntl.flock`` on ``run.lock`` inside it): a second
run into the same folder stops with one line naming the holder's pid."""

from __future__ import annotations

import fcntl
import json
import os
import shutil
import socket
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import yaml
from rich.console import Console

from . import provenance
from .errors import BenchError, check_out_dir, ensure_dir, os_error, show_path

CONFIG = "config.yaml"
METRICS = "metrics.json"
#: The evaluated cells with their per-episode records, written as each cell finishes (``evaluate.py``).
EVAL_CELLS = "eval_cells.json"
#: Written by the training loop when it stops on a non-finite loss or gradient (``train.py``); report lists why.
FAILED = "failed.json"
#: The lock file a run holds while it writes its folder (:func:`lock_run_dir`); removed when the run ends.
LOCK = "run.lock"
#: Config entries that locate inputs but do not change the run (moving the demos folder is fine).
_LOCATION_KEYS = ("demos", "device")
#: Config entries that choose what is evaluated, not what is trained.
_EVAL_KEYS = ("group", "split", "eval", "eval_cells")
#: The files that hold a finished training (``train.py``'s checkpoint and log).
_TRAINING_FILES = ("checkpoint.pt", "train_log.csv")


def _diff(a: Any, b: Any, prefix: str = "") -> str | None:
    """The first key path where ``a`` and ``b`` differ."""
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b), key=str):
            if k not in a or k not in b:
                return f"{prefix}{k}"
            d = _diff(a[k], b[k], f"{prefix}{k}.")
            if d:
                return d
        return None
    return None if a == b else prefix.rstrip(".") or "(root)"


def _comparable(cfg: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in cfg.items() if k not in _LOCATION_KEYS}


def check_saved_config(run_dir: Path, cfg: dict[str, Any]) -> None:
    """An existing ``config.yaml`` in ``run_dir`` must hold ``cfg`` (location keys aside), else BenchError naming
    the first key path that differs."""
    cfg_path = run_dir / CONFIG
    if not cfg_path.exists():
        return
    if {p.name for p in run_dir.iterdir()} <= {CONFIG, "run.log", LOCK}:
        return  # a config that never trained or evaluated (e.g. a run that failed early) does not block a retry
    saved = _read_config(cfg_path)
    here = json.loads(json.dumps(_comparable(cfg)))
    diff = _diff(_comparable(saved), here)
    if diff:
        raise BenchError(
            f"this run folder holds a different config ({diff!r} differs); use another --out or delete the "
            "folder to start over",
            cfg_path,
            diff,
        )


def _read_config(cfg_path: Path) -> dict[str, Any]:
    """The ``config.yaml`` of an existing run folder; unreadable, not UTF-8, malformed or not a mapping: one
    BenchError naming it (the folder is never overwritten)."""
    from .grid.config import load_yaml

    hint = "; move the folder away or use another --out"
    try:
        saved = load_yaml(cfg_path)
    except BenchError as exc:
        raise BenchError(f"config.yaml of an existing run folder: {exc.message}{hint}", cfg_path, exc.field) from None
    if saved is None:
        return {}
    if not isinstance(saved, dict):
        raise BenchError(f"config.yaml of an existing run folder is not a mapping{hint}", cfg_path)
    return saved


def complete_metrics(run_dir: Path) -> dict[str, Any] | None:
    """The metrics of a finished run (``metrics.json`` that parses and says ``"complete": true``), else None."""
    try:
        metrics = json.loads((run_dir / METRICS).read_text())
    except (OSError, ValueError):
        return None
    return metrics if isinstance(metrics, dict) and metrics.get("complete") is True else None


def write_config(run_dir: Path, cfg: dict[str, Any], method_file: Path) -> None:
    """``config.yaml``, the first file of a run folder: the resolved config under a line naming the command."""
    ensure_dir(run_dir, "--out")
    (run_dir / CONFIG).write_text(
        f"# Resolved config of `{provenance.command_line()}` (method file {method_file.name}).\n"
        + yaml.safe_dump(cfg, sort_keys=False)
    )


def write_metrics(run_dir: Path, metrics: dict[str, Any]) -> Path:
    """``metrics.json``, the last file of a run folder (written atomically: its presence marks the run done)."""
    tmp = run_dir / (METRICS + ".tmp")
    tmp.write_text(json.dumps(metrics, indent=1) + "\n")
    os.replace(tmp, run_dir / METRICS)
    return run_dir / METRICS


def check_run_dir(run_dir: Path, cfg: dict[str, Any], console: Console) -> dict[str, Any] | None:
    """A complete run with this config -> its metrics (announced and skipped); a different config ->
    BenchError; otherwise None (train, or resume). An ``--out`` the file system refuses (too long, a file; a
    read-only folder unless the run in it is complete) is a BenchError naming it, before anything is written."""
    check_out_dir(run_dir, "--out", writable=False)
    check_saved_config(run_dir, cfg)
    metrics = complete_metrics(run_dir)
    if metrics is not None:
        console.print(
            f"already complete: {run_dir} (average success {metrics.get('avg_success_once', 0):.2f}; skipped, "
            "delete the folder to rerun)"
        )
        return metrics
    check_out_dir(run_dir, "--out")  # this run will write: the folder must be writable
    return None


def training_identity(cfg: dict[str, Any]) -> dict[str, Any]:
    """What decides a trained model: the resolved config without its location and evaluation entries, plus the
    set of cells it is trained on (the split's training cells, and its test cells for ``train_on_test``)."""
    ident = {k: v for k, v in _comparable(cfg).items() if k not in _EVAL_KEYS}
    split = cfg.get("split") or {}
    cells = list(split.get("train") or []) + (list(split.get("test") or []) if cfg.get("train_on_test") else [])
    ident["training_cells"] = sorted(str(c) for c in cells)
    return json.loads(json.dumps(ident))


def trained_sibling(run_dir: Path, cfg: dict[str, Any]) -> Path | None:
    """A finished run of the same method and seed in another group of the same protocol
    (``<protocol>/<group>/<method>/seed<k>``) whose :func:`training_identity` equals ``cfg``'s, or None. The
    oracle is one: trained on train + test cells, its training set is the whole grid in every canonical group."""
    run_dir = Path(run_dir)
    want = training_identity(cfg)
    for other in sorted(run_dir.parent.parent.parent.glob(f"*/{run_dir.parent.name}/{run_dir.name}")):
        if other.resolve() == run_dir.resolve() or complete_metrics(other) is None:
            continue
        if not all((other / f).is_file() for f in _TRAINING_FILES):
            continue
        try:
            saved = yaml.safe_load((other / CONFIG).read_text(encoding="utf-8")) or {}
        except (OSError, ValueError, RecursionError, yaml.YAMLError):  # ValueError: not UTF-8
            continue
        if isinstance(saved, dict) and training_identity(saved) == want:
            return other
    return None


def demos_differ(run_dir: Path, demos: dict[str, str]) -> list[str]:
    """The cells whose demonstrations differ between ``run_dir``'s checkpoint and ``demos`` (per-cell
    fingerprints); empty without a checkpoint or for one that records none."""
    from .checkpoint import CHECKPOINT, load_checkpoint

    path = Path(run_dir) / CHECKPOINT
    if not path.is_file():
        return []
    trained = (load_checkpoint(path).get("extra") or {}).get("demos")
    if not isinstance(trained, dict):
        return []
    return sorted(c for c in set(trained) | set(demos) if trained.get(c) != demos.get(c))


def reuse_training(
    run_dir: Path, cfg: dict[str, Any], console: Console, demos: dict[str, str] | None = None
) -> Path | None:
    """Before a run trains: copy a :func:`trained_sibling`'s checkpoint and training log into ``run_dir`` (the
    trainer then finds its training complete), announced; returns the sibling, or None when there is none,
    ``run_dir`` has a checkpoint of its own already, or the sibling trained on other demonstrations than
    ``demos`` (per-cell fingerprints; then this run trains its own)."""
    run_dir = Path(run_dir)
    if (run_dir / _TRAINING_FILES[0]).exists():
        return None
    sibling = trained_sibling(run_dir, cfg)
    if sibling is None:
        return None
    differ = demos_differ(sibling, demos) if demos is not None else []
    if differ:
        console.print(
            f"not reusing {sibling}: it trained on other demonstrations in {len(differ)} cell(s) ({', '.join(differ)})"
        )
        return None
    ensure_dir(run_dir, "--out")
    for name in reversed(_TRAINING_FILES):  # the checkpoint last: its presence means the copy is whole
        tmp = run_dir / (name + ".tmp")
        shutil.copyfile(sibling / name, tmp)
        os.replace(tmp, run_dir / name)
    console.print(f"same training cells and config as {sibling}: its trained checkpoint reused, not retrained")
    return sibling


# -- the lock -------------------------------------------------------------------------------------------------
def _missing_dirs(path: Path) -> list[Path]:
    """The folders of ``path`` (itself included) that do not exist yet, outermost first."""
    out: list[Path] = []
    p = Path(os.path.abspath(path))
    while not p.exists() and p.parent != p:
        out.append(p)
        p = p.parent
    return out[::-1]


def _holder(fd: int) -> str:
    try:
        text = os.pread(fd, 512, 0).decode("utf-8", "replace").strip()
    except OSError:
        text = ""
    return text.splitlines()[0] if text else "pid unknown (it is starting)"


@contextmanager
def lock_run_dir(run_dir: str | Path) -> Iterator[Path]:
    """Hold the run folder ``run_dir`` exclusively while a run writes it::

        with lock_run_dir(run_dir):
            done = check_run_dir(run_dir, cfg, console)
            ...  # train, evaluate, write_metrics

    Creates ``run_dir`` (:func:`~modp_bench.errors.ensure_dir`: an ``--out`` the file system refuses is one
    BenchError) and takes ``fcntl.flock(LOCK_EX | LOCK_NB)`` on ``run_dir/run.lock``, which records
    ``pid <pid> on <host> since <time>``. Another process holding it: BenchError naming the lock file and the
    holder's pid, nothing written. On exit (normal, BenchError, KeyboardInterrupt) the lock file is removed and
    the lock released, and the folders this call created are removed again if the run left them empty; a killed
    process releases the lock with its file descriptor (a leftover ``run.lock`` holds no lock). Yields the lock
    file's path. Not re-entrant: a second ``lock_run_dir`` on the same folder in the same process also fails.
    """
    run_dir = Path(run_dir)
    check_out_dir(run_dir, "--out")
    created = _missing_dirs(run_dir)
    ensure_dir(run_dir, "--out")
    path = run_dir / LOCK
    fd = -1
    try:
        while True:
            try:
                fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
            except OSError as exc:
                raise os_error(exc, path, "--out", "cannot create the run folder's lock") from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = _holder(fd)
                os.close(fd)
                fd = -1
                raise BenchError(
                    f"another run is writing this run folder ({holder}); wait for it to finish or stop it",
                    show_path(path),
                ) from None
            except OSError as exc:
                raise os_error(exc, path, "--out", "cannot lock the run folder") from None
            try:  # the holder may have removed the file between our open and our flock: lock the new one
                st, now = os.fstat(fd), os.stat(path)
                same = (st.st_dev, st.st_ino) == (now.st_dev, now.st_ino)
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
            fd = -1
        since = time.strftime("%Y-%m-%d %H:%M:%S")
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"pid {os.getpid()} on {socket.gethostname()} since {since}\n".encode(), 0)
        try:
            yield path
        finally:
            try:
                os.unlink(path)  # while still holding the lock (see the inode check above)
            except FileNotFoundError:
                pass
    finally:
        if fd >= 0:
            os.close(fd)
        for d in reversed(created):  # innermost first; stops at the first folder the run wrote into
            try:
                d.rmdir()
            except OSError:
                break
