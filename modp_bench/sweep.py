"""`modp-bench sweep`: every (group, method, seed) not already complete, each in its own process.

Each run is the real CLI, ``python -m modp_bench run ...``, started as a subprocess whose stdout and stderr go to
``<run_dir>/run.log`` (appended to, so a resumed run keeps the log of its earlier attempts). A run counts as done
when its ``metrics.json`` says ``complete: true`` (docs/architecture.md, "Run folders"); those are skipped.

Backends
    ``local``  at most ``--workers`` runs at a time on this machine. Each run already is its own OS process, so
               the pool (``concurrent.futures.ThreadPoolExecutor``) only holds one waiting thread per running
               process; threads are what lets the live table see exactly which runs are running.
    ``ray``    the same subprocesses, each inside a Ray task (``num_cpus=1``) on an existing cluster
               (``ray.init(address=...)``); at most ``--workers`` tasks in flight. The runs folder, the checkout
               and the virtual environment must be at the same paths on every node (a shared filesystem),
               because each task writes its run folder where the driver will read it. Ray is optional:
               ``pip install modp-bench[ray]``.

Order: a method whose YAML names a ``base_method`` (MoDP and its ablations start from pi_base, the HPT model of
the same group and seed) waits for that run of its (group, seed); a base method the sweep does not list is added
to it. If the base run fails, the dependent run is not started and counts as failed. Runs are queued seed-major
(every group's seed 0 first), so a sweep cut short still leaves complete seeds.
"""

from __future__ import annotations

import json
import os
import shlex
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from .errors import BenchError, check_out_dir
from .run_folder import METRICS, complete_metrics

STATUS_STYLE = {
    "queued": "dim",
    "running": "yellow",
    "done": "green",
    "skipped": "green",
    "failed": "bold red",
    "blocked": "red",
    "interrupted": "red",
}


@dataclass(frozen=True)
class RunSpec:
    """One run of the sweep, and where its folder and log live."""

    protocol: str
    group: str
    method: str
    seed: int
    profile: str
    episodes: int | None  # None: the method's eval.episodes
    out: Path
    overrides: tuple[tuple[str, str], ...] = ()
    #: the run's inputs where they are not the defaults: ("--grid", path), ("--splits", path), ("--demos", path)
    inputs: tuple[tuple[str, str], ...] = ()

    @property
    def run_dir(self) -> Path:
        return self.out / self.protocol / self.group / self.method / f"seed{self.seed}"

    @property
    def log_path(self) -> Path:
        return self.run_dir / "run.log"

    @property
    def name(self) -> str:
        return f"{self.group}/{self.method}/seed{self.seed}"


def run_argv(spec: RunSpec, python: str | None = None) -> list[str]:
    """The command line of one run: the real CLI in a fresh interpreter."""
    argv = [python or sys.executable, "-m", "modp_bench", "run", "--method", spec.method, "--group", spec.group]
    argv += ["--protocol", spec.protocol, "--seed", str(spec.seed), "--profile", spec.profile]
    if spec.episodes is not None:
        argv += ["--episodes", str(spec.episodes)]
    argv += ["--out", str(spec.out)]
    for option, value in spec.inputs:
        argv += [option, value]
    for key, value in spec.overrides:
        argv += ["--set", f"{key}={value}"]
    return argv


def execute(
    argv: Sequence[str],
    log_path: str | Path,
    cwd: str | Path,
    env: Mapping[str, str] | None = None,
    procs: dict[int, subprocess.Popen] | None = None,
) -> dict[str, Any]:
    """Run ``argv`` with stdout+stderr appended to ``log_path``; return exit status, times, host, log tail.

    ``env`` entries are added to this process's environment. ``procs`` (local backend) registers the child so
    the sweep can terminate it on Ctrl-C.
    """
    log_path = Path(log_path)
    log_path.parent.mkdir(parents=True, exist_ok=True)
    started = time.time()
    host = socket.gethostname()
    with open(log_path, "a") as log:
        stamp = datetime.fromtimestamp(started, UTC).isoformat(timespec="seconds")
        log.write(f"\n=== modp-bench sweep on {host} at {stamp}: {shlex.join(argv)}\n")
        log.flush()
        proc = subprocess.Popen(
            list(argv),
            stdout=log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            cwd=str(cwd),
            env={**os.environ, **(env or {})},
        )
        if procs is not None:
            procs[proc.pid] = proc
        try:
            rc = proc.wait()
        finally:
            if procs is not None:
                procs.pop(proc.pid, None)
        log.write(f"=== exit status {rc} after {time.time() - started:.1f} s\n")
    try:
        tail = log_path.read_text(errors="replace")[-4000:]
    except OSError:
        tail = ""
    return {"rc": rc, "started": started, "ended": time.time(), "host": host, "tail": tail}


@dataclass
class Job:
    spec: RunSpec
    argv: list[str]
    status: str = "queued"
    depends_on: Job | None = None
    started: float | None = None
    ended: float | None = None
    rc: int | None = None
    host: str = ""
    message: str = ""
    handle: Any = field(default=None, repr=False)

    def elapsed(self, now: float) -> float | None:
        if self.started is None:
            return None
        return (self.ended or now) - self.started


# --------------------------------------------------------------------------------------------------------------
# Argument parsing
# --------------------------------------------------------------------------------------------------------------


def parse_groups(text: str) -> list[str]:
    from .splits import GROUPS, normalize_group

    if text.strip() in ("all", "*"):
        return list(GROUPS)
    items = [t.strip() for t in text.split(",") if t.strip()]
    if not items:
        raise BenchError("no groups given", None, "--groups")
    out: list[str] = []
    for item in items:
        try:
            g = normalize_group(item)
        except BenchError as exc:
            raise BenchError(exc.message, None, "--groups") from None
        if g not in out:
            out.append(g)
    return out


def known_methods() -> list[str]:
    """Method files on the method search path (:func:`modp_bench.methods.method_dirs`)."""
    from .methods import known_methods as known

    return known()


def parse_methods(text: str) -> list[str]:
    items = list(dict.fromkeys(t.strip() for t in text.split(",") if t.strip()))
    if not items:
        raise BenchError("no methods given", None, "--methods")
    known = known_methods()
    for m in items:
        if known and m not in known:
            raise BenchError(f"unknown method {m!r} (known: {', '.join(known)})", None, "--methods")
    return items


#: More runs per method and group than any sweep here could finish: a typo, refused before any list is built.
MAX_SEEDS = 1000


def parse_seeds(text: str) -> list[int]:
    """``0,1,2`` or ranges such as ``0-4``; at most :data:`MAX_SEEDS` seeds, each a valid training seed."""
    from .config import MAX_SEED

    out: list[int] = []
    seen: set[int] = set()
    for item in [t.strip() for t in text.split(",") if t.strip()]:
        try:
            if "-" in item[1:]:
                lo_text, hi_text = item.split("-", 1)
                lo, hi = int(lo_text), int(hi_text)
                if hi < lo:
                    raise ValueError
            else:
                lo = hi = int(item)
        except ValueError:
            raise BenchError(f"{item!r} is not a seed or a range LOW-HIGH", None, "--seeds") from None
        if lo < 0 or hi > MAX_SEED:
            raise BenchError(f"{item!r}: seeds are in [0, {MAX_SEED}]", None, "--seeds")
        if hi - lo + 1 + len(seen) > MAX_SEEDS:
            raise BenchError(f"{item!r}: more than {MAX_SEEDS} seeds in one sweep", None, "--seeds")
        for v in range(lo, hi + 1):
            if v not in seen:
                seen.add(v)
                out.append(v)
    if not out:
        raise BenchError("no seeds given", None, "--seeds")
    return out


def base_method(method: str) -> str | None:
    """The method a run of ``method`` builds on (its YAML's ``base_method``: MoDP and its ablations start from
    pi_base, the HPT run of the same group and seed), or None."""
    from .methods import load_method

    raw, _ = load_method(method)
    base = raw.get("base_method")
    return str(base) if base else None


def trains_on_test(method: str) -> bool:
    """Whether ``method`` trains on the held-out cells too (the oracle): then its training set is the same in every
    group whose train + test cells are the same, and one run's training serves the others."""
    from .methods import resolve_method

    cfg, _ = resolve_method(method, "quick", None, None, None)
    return bool(cfg.get("train_on_test"))


def _current_split(
    protocol: str, group: str, splits_dir: Path, grid_path: Path | None = None
) -> tuple[Any, Any] | None:
    """(grid, current split file) of a group, or None if the split cannot be loaded here (e.g. another suite)."""
    try:
        from .grid.config import load_grid
        from .splits import load_split, split_path

        grid = load_grid(grid_path)
        return grid, load_split(split_path(splits_dir, protocol, group), grid)
    except (BenchError, OSError):
        return None


def split_cells(
    protocol: str, group: str, splits_dir: Path = Path("splits"), grid_path: Path | None = None
) -> frozenset | None:
    """Train + test cells of a split file, or None if it cannot be loaded here."""
    loaded = _current_split(protocol, group, splits_dir, grid_path)
    return None if loaded is None else frozenset(loaded[1].train) | frozenset(loaded[1].test)


def current_hashes(
    protocol: str, group: str, splits_dir: Path = Path("splits"), grid_path: Path | None = None
) -> tuple[str, str] | None:
    """(grid hash, split hash) of the grid and the current split file; None if the split cannot be loaded here
    (e.g. another suite)."""
    loaded = _current_split(protocol, group, splits_dir, grid_path)
    return None if loaded is None else (loaded[0].hash(), loaded[1].split_hash())


def stale_reason(
    spec: RunSpec,
    metrics: Mapping[str, Any],
    splits_dir: Path = Path("splits"),
    cache: dict[tuple[str, str], tuple[str, str] | None] | None = None,
    grid_path: Path | None = None,
) -> str | None:
    """Why a complete run no longer matches the packaged grid / the current split file (None: it does, or the
    split cannot be loaded here). ``cache`` keeps the hashes per (protocol, group) across the runs of a plan."""
    cache = {} if cache is None else cache
    key = (spec.protocol, spec.group)
    if key not in cache:
        cache[key] = current_hashes(spec.protocol, spec.group, splits_dir, grid_path)
    hashes = cache[key]
    if hashes is None:
        return None
    grid_hash, split_hash = hashes
    if metrics.get("grid_hash") not in (None, grid_hash):
        return f"grid hash {metrics['grid_hash']} != {grid_hash}"
    if metrics.get("split_hash") not in (None, split_hash):
        return f"split hash {metrics['split_hash']} != {split_hash}"
    return None


def check_methods(
    methods: Sequence[str], profile: str, episodes: int | None, overrides: Mapping[str, str]
) -> dict[str, int]:
    """Resolve every method's config under ``profile`` and the ``--set`` overrides before any run starts (a bad
    profile, key or value is one BenchError, not one failed run per job); returns each method's evaluation
    episodes."""
    from .methods import check_config, resolve_method

    out = {}
    for m in methods:
        cfg, path = resolve_method(m, profile, None, episodes, dict(overrides))
        out[m] = check_config(cfg, path).eval.episodes
    return out


def with_base_methods(methods: Sequence[str]) -> list[str]:
    """``methods`` with every base method they build on that is not listed (and its own base, and so on) added in
    front: its run is needed first, and two runs building on it must not both start it."""
    added: list[str] = []
    for m in methods:
        chain, base = [], base_method(m)
        while base and base not in methods and base not in added and base not in chain:
            chain.append(base)
            base = base_method(base)
        added = chain[::-1] + added
    return [*added, *methods]


def plan(
    protocol: str,
    groups: Sequence[str],
    methods: Sequence[str],
    seeds: Sequence[int],
    profile: str,
    episodes: int | None,
    out: Path,
    overrides: Mapping[str, str],
    argv_builder: Callable[[RunSpec], list[str]],
    expected_episodes: Mapping[str, int] | None = None,
    splits_dir: Path = Path("splits"),
    grid_path: Path | None = None,
    demos: Path | None = None,
) -> list[Job]:
    """Jobs in queue order (seed-major, base methods first), completed runs marked ``skipped``, a run that builds
    on a base run (``base_method``) depending on it, and a ``train_on_test`` run on the first queued run of the
    same method and seed whose train + test cells are the same (it then reuses that training:
    :func:`modp_bench.run_folder.reuse_training`)."""
    inputs = tuple(
        (option, str(value))
        for option, value in (("--grid", grid_path), ("--splits", splits_dir), ("--demos", demos))
        if value is not None and not (option == "--splits" and Path(value) == Path("splits"))
    )
    methods = with_base_methods(methods)
    bases = {m: base_method(m) for m in methods}
    on_test = {m for m in methods if trains_on_test(m)}
    cells_of: dict[str, frozenset | None] = {}
    first_trainer: dict[tuple[str, int], Job] = {}

    def cells(group: str) -> frozenset | None:
        if group not in cells_of:
            cells_of[group] = split_cells(protocol, group, splits_dir, grid_path)
        return cells_of[group]

    order = sorted(methods, key=lambda m: (m not in bases.values(), methods.index(m)))
    jobs: list[Job] = []
    hashes: dict[tuple[str, str], tuple[str, str] | None] = {}
    for seed in seeds:
        for group in groups:
            base_jobs: dict[str, Job] = {}
            for method in order:
                spec = RunSpec(protocol, group, method, seed, profile, episodes, out, tuple(overrides.items()), inputs)
                job = Job(spec, argv_builder(spec))
                if complete_metrics(spec.run_dir) is not None:
                    job.status = "skipped"
                    m = complete_metrics(spec.run_dir) or {}
                    eps = {c.get("episodes") for c in (m.get("cells") or {}).values() if isinstance(c, dict)}
                    diffs = []
                    if m.get("profile") not in (None, profile):
                        diffs.append(f"profile {m.get('profile')}")
                    want = episodes if episodes is not None else (expected_episodes or {}).get(method)
                    if eps and want is not None and eps != {want}:
                        diffs.append(f"episodes {sorted(eps)}")
                    job.message = "complete already" + (f" ({', '.join(diffs)} != requested)" if diffs else "")
                    stale = stale_reason(spec, m, splits_dir, hashes, grid_path)
                    if stale:  # never skip (and so later report) a run of another grid or split as if current
                        job.status = "failed"
                        job.message = f"stale run ({stale}): delete {spec.run_dir} to rerun it"
                base_jobs[method] = job
                base_job = base_jobs.get(bases[method] or "")
                if base_job is not None and base_job.status != "skipped":
                    job.depends_on = base_job
                if method in on_test and job.status == "queued" and job.depends_on is None:
                    first = first_trainer.get((method, seed))
                    here = cells(group)
                    if first is not None and here is not None and here == cells(first.spec.group):
                        job.depends_on = first
                    else:
                        first_trainer.setdefault((method, seed), job)
                jobs.append(job)
    return jobs


# --------------------------------------------------------------------------------------------------------------
# Backends
# --------------------------------------------------------------------------------------------------------------


class LocalBackend:
    """At most ``workers`` run processes at a time on this machine."""

    name = "local"

    def __init__(self, workers: int, cwd: Path) -> None:
        self.pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="sweep")
        self.cwd = cwd
        self.procs: dict[int, subprocess.Popen] = {}
        threads = os.environ.get("MODP_THREADS") or str(max(1, (os.cpu_count() or 1) // workers))
        # cli.py's configure() already set OMP_NUM_THREADS for this process; each run gets its share instead.
        self.env = {"MODP_THREADS": threads, "OMP_NUM_THREADS": threads}

    def submit(self, job: Job) -> Future:
        return self.pool.submit(execute, job.argv, job.spec.log_path, self.cwd, self.env, self.procs)

    def wait(self, handles: Sequence[Future], timeout: float) -> list[tuple[Future, dict | BaseException]]:
        done, _ = wait(handles, timeout=timeout, return_when=FIRST_COMPLETED)
        out = []
        for fut in done:
            exc = fut.exception()
            out.append((fut, exc if exc is not None else fut.result()))
        return out

    def cancel(self) -> None:
        for proc in list(self.procs.values()):
            proc.terminate()
        deadline = time.time() + 10
        for proc in list(self.procs.values()):
            try:
                proc.wait(timeout=max(0.1, deadline - time.time()))
            except subprocess.TimeoutExpired:
                proc.kill()

    def close(self) -> None:
        self.pool.shutdown(wait=True, cancel_futures=True)


class RayBackend:
    """The same subprocesses, one per Ray task, on an existing cluster."""

    name = "ray"

    def __init__(self, address: str | None, cwd: Path) -> None:
        try:
            import ray
        except ImportError:
            raise BenchError(
                "Ray is not installed: pip install modp-bench[ray] (or pip install 'ray[default]')", None, "--backend"
            ) from None
        self.ray = ray
        self.owns = False
        if not ray.is_initialized():
            target = address or "auto"
            try:
                ray.init(address=target, log_to_driver=False)
            except (ConnectionError, RuntimeError, ValueError) as exc:
                first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
                raise BenchError(
                    f"cannot connect to a Ray cluster at {target!r} ({first}); start one with `ray start --head` "
                    "or pass its address",
                    None,
                    "--address",
                ) from None
            self.owns = True
        self.cwd = cwd
        self.remote = ray.remote(num_cpus=1, max_retries=0)(execute)
        self.env = {"MODP_THREADS": "1", "OMP_NUM_THREADS": "1"}

    def submit(self, job: Job) -> Any:
        return self.remote.remote(job.argv, str(job.spec.log_path), str(self.cwd), self.env)

    def wait(self, handles: Sequence[Any], timeout: float) -> list[tuple[Any, dict | BaseException]]:
        done, _ = self.ray.wait(list(handles), num_returns=1, timeout=timeout)
        out = []
        for ref in done:
            try:
                out.append((ref, self.ray.get(ref)))
            except Exception as exc:  # noqa: BLE001 - a task error is one failed run, not the sweep's end
                out.append((ref, exc))
        return out

    def cancel(self) -> None:
        pass  # the caller cancels the refs it holds

    def cancel_refs(self, refs: Sequence[Any]) -> None:
        for ref in refs:
            self.ray.cancel(ref, force=True)

    def close(self) -> None:
        if self.owns:
            self.ray.shutdown()


# --------------------------------------------------------------------------------------------------------------
# The sweep
# --------------------------------------------------------------------------------------------------------------


def _fmt_elapsed(seconds: float | None) -> str:
    if seconds is None:
        return ""
    s = int(seconds)
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


def status_table(jobs: Sequence[Job], title: str, now: float) -> Any:
    from rich.table import Table
    from rich.text import Text

    counts = {s: sum(1 for j in jobs if j.status == s) for s in STATUS_STYLE}
    summary = ", ".join(f"{n} {s}" for s, n in counts.items() if n)
    table = Table(title=f"{title} — {summary}", title_justify="left")
    for col in ("run", "status", "elapsed", "host", "log / note"):
        table.add_column(col, overflow="fold")
    for j in jobs:
        note = j.message if j.status in ("skipped", "blocked") else str(j.spec.log_path)
        if j.status == "failed" and j.message:
            note = f"{j.message}; log: {j.spec.log_path}"
        status = j.status if j.status != "skipped" else "done (existing)"
        table.add_row(
            Text(j.spec.name),
            Text(status, style=STATUS_STYLE[j.status]),
            _fmt_elapsed(j.elapsed(now)),
            Text(j.host),
            Text(note),
        )
    return table


def _finish(job: Job, result: dict | BaseException) -> None:
    job.ended = time.time()
    if isinstance(result, BaseException):
        job.status, job.message = "failed", f"{type(result).__name__}: {result}".splitlines()[0]
        return
    job.rc = int(result["rc"])
    job.started = float(result.get("started", job.started or job.ended))
    job.ended = float(result.get("ended", job.ended))
    job.host = str(result.get("host", ""))
    if not job.spec.log_path.exists() and result.get("tail"):
        job.spec.log_path.parent.mkdir(parents=True, exist_ok=True)
        job.spec.log_path.write_text(result["tail"])  # a Ray node without the shared filesystem
    if job.rc != 0:
        job.status, job.message = "failed", f"exit status {job.rc}"
    elif complete_metrics(job.spec.run_dir) is None:
        job.status, job.message = "failed", f"exited 0 but {job.spec.run_dir / METRICS} is not complete"
    else:
        job.status = "done"


def run_jobs(jobs: Sequence[Job], backend: Any, workers: int, console: Any, title: str, refresh_s: float) -> bool:
    """Schedule ``jobs`` on ``backend`` (``workers`` at a time, dependencies first) under a live table.

    Returns False when interrupted (Ctrl-C): running runs are terminated and marked ``interrupted``.
    """
    from rich.live import Live

    by_handle: dict[Any, Job] = {}
    with Live(status_table(jobs, title, time.time()), console=console, refresh_per_second=4) as live:
        try:
            while True:
                for j in jobs:
                    if (
                        j.status == "queued"
                        and j.depends_on is not None
                        and j.depends_on.status
                        in (
                            "failed",
                            "blocked",
                            "interrupted",
                        )
                    ):
                        j.status = "blocked"
                        j.message = f"not started: {j.depends_on.spec.name} failed (log: {j.depends_on.spec.log_path})"
                for j in jobs:
                    if len(by_handle) >= workers:
                        break
                    if j.status == "queued" and (j.depends_on is None or j.depends_on.status in ("done", "skipped")):
                        j.status, j.started = "running", time.time()
                        j.handle = backend.submit(j)
                        by_handle[j.handle] = j
                if not by_handle:
                    break
                for handle, result in backend.wait(list(by_handle), timeout=refresh_s):
                    _finish(by_handle.pop(handle), result)
                live.update(status_table(jobs, title, time.time()))
        except KeyboardInterrupt:
            if isinstance(backend, RayBackend):
                backend.cancel_refs(list(by_handle))
            backend.cancel()
            for j in by_handle.values():
                j.status, j.ended, j.message = "interrupted", time.time(), "interrupted (rerun the sweep to resume)"
            live.update(status_table(jobs, title, time.time()))
            return False
        live.update(status_table(jobs, title, time.time()))
    if not console.is_terminal:
        console.line()  # Live leaves its last frame without a newline on a non-terminal
    return True


def _append_record(path: Path, record: Mapping[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as fh:
        fh.write(json.dumps(record) + "\n")


def _interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


def sweep_cmd(
    protocol: str,
    groups: str,
    methods: str,
    seeds: str,
    workers: int,
    backend: str,
    address: str | None,
    profile: str,
    episodes: int | None,
    out: Path,
    overrides: Mapping[str, str],
    *,
    splits_dir: Path = Path("splits"),
    grid_path: Path | None = None,
    demos: Path | None = None,
    argv_builder: Callable[[RunSpec], list[str]] = run_argv,
    console: Any = None,
    refresh_s: float = 0.5,
) -> int:
    """`modp-bench sweep`; returns the exit status (0: every run done; 1: some failed; 130: interrupted).

    ``argv_builder`` maps a :class:`RunSpec` to the command line of its run (tests point it at a cheap script;
    the subprocess, log and scheduling machinery stay the same).
    """
    from rich.console import Console

    from .provenance import collect
    from .splits import normalize_protocol

    console = console or Console()
    try:
        protocol = normalize_protocol(protocol)
    except BenchError as exc:
        raise BenchError(exc.message, None, "--protocol") from None
    if workers < 1:
        raise BenchError("must be at least 1", None, "--workers")
    if episodes is not None and episodes < 1:
        raise BenchError("must be at least 1", None, "--episodes")
    if backend not in ("local", "ray"):
        raise BenchError(f"unknown backend {backend!r} (known: local, ray)", None, "--backend")
    if address and backend != "ray":
        raise BenchError("only used with --backend ray", None, "--address")
    check_out_dir(out, "--out")
    method_list = parse_methods(methods)
    expected = check_methods(method_list, profile, episodes, overrides)
    jobs = plan(
        protocol,
        parse_groups(groups),
        method_list,
        parse_seeds(seeds),
        profile,
        episodes,
        Path(out),
        dict(overrides),
        argv_builder,
        expected,
        splits_dir=Path(splits_dir),
        grid_path=grid_path,
        demos=demos,
    )
    todo = [j for j in jobs if j.status == "queued"]
    title = f"modp-bench sweep --protocol {protocol} ({backend}, {workers} worker(s))"
    if not todo:
        console.print(status_table(jobs, title, time.time()))
        console.print(f"all {len(jobs)} runs are complete already; nothing to do")
        return 0
    prov = collect()
    be = LocalBackend(workers, Path.cwd()) if backend == "local" else RayBackend(address, Path.cwd())
    t0 = time.time()
    started = datetime.now(UTC).isoformat(timespec="seconds")
    # `kill <sweep>` (SIGTERM) stops it as Ctrl-C does: the runs are terminated and the record is written.
    # Without this the sweep would die at once and leave its runs going on unsupervised.
    on_term = None
    if threading.current_thread() is threading.main_thread():
        on_term = signal.signal(signal.SIGTERM, _interrupt)
    try:
        finished = run_jobs(jobs, be, workers, console, title, refresh_s)
    finally:
        if on_term is not None:
            signal.signal(signal.SIGTERM, on_term)
        be.close()
        wall = time.time() - t0
    record = {
        "started": started,
        "wall_s": round(wall, 3),
        "command": prov["command"],
        "backend": backend,
        "workers": workers,
        "address": address,
        "protocol": protocol,
        "profile": profile,
        "episodes": episodes,
        "overrides": dict(overrides),
        "interrupted": not finished,
        "jobs": [
            {
                "group": j.spec.group,
                "method": j.spec.method,
                "seed": j.spec.seed,
                "status": j.status,
                "rc": j.rc,
                "elapsed_s": None if j.elapsed(time.time()) is None else round(j.elapsed(time.time()), 3),
                "host": j.host,
                "log": str(j.spec.log_path),
                "message": j.message,
            }
            for j in jobs
        ],
        "provenance": prov,
    }
    record_path = Path(out) / protocol / "sweeps.jsonl"
    _append_record(record_path, record)
    failed = [j for j in jobs if j.status in ("failed", "blocked")]
    for j in failed:
        where = "" if j.status == "blocked" else f" — log: {j.spec.log_path}"
        console.print(f"failed: {j.spec.name} — {j.message}{where}", style="red", markup=False)
    ran = sum(1 for j in jobs if j.status in ("done", "failed"))
    console.print(f"sweep wall time {_fmt_elapsed(wall)} for {ran} run(s); recorded in {record_path}", markup=False)
    if not finished:
        console.print("interrupted: rerun the same command to resume (completed runs are skipped)", style="red")
        return 130
    return 1 if failed else 0
