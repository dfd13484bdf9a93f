"""``modp-bench collect`` (grid suite): N successful scripted demonstrations per cell, resumably.

Each cell is collected in *chunks* of ``chunk_size`` kept episodes: chunk c tries consecutive demo seeds, from
where chunk c-1 stopped (chunk 0 from ``DEMO_SEED_START``), until it has ``chunk_size`` successes (the last
chunk: as many as are still needed). Every chunk runs in a freshly built env wrapped in ManiSkill's
``RecordEpisode``; successful episodes are flushed to ``<out>/<agent>_<env>.partial/chunk_<c>.h5/.json``,
failed ones are discarded and counted. A fresh env per chunk matters: PhysX's CPU solver keeps contact caches
across resets, so an episode's exact floats depend on the episodes simulated before it in the same scene. With
chunks that always start from a new scene, a rerun after a kill re-simulates at most the interrupted chunk and
ends with byte-identical trajectories and the same seeds as an uninterrupted run.

Commit protocol (no partial file ever looks complete): a chunk is written under a ``.tmp`` name and renamed,
then recorded in ``progress.json`` (written atomically). When N successes are in, the chunks are merged with
ManiSkill's ``merge_trajectories`` into ``<stem>.tmp.h5/.json``, the ``modp`` block (``complete: true``) is added
to the JSON, the HDF5 is renamed into place and the JSON last -- the JSON is the completion marker -- and the
partial folder is removed. A complete cell is skipped; a foreign, truncated or mismatching file stops the
command before anything runs (BenchError naming the file and field) and is never overwritten.

Damage found on a rerun is recovered, never a dead end: a chunk that does not hold what ``progress.json``
recorded is dropped and collected again (:func:`drop_damaged_chunks`), and a ``progress.json`` that is not UTF-8
or not JSON (it is written atomically, so this is outside damage) starts the cell over; each says so in one
line. ``kill -TERM`` to a ``--workers N`` parent is forwarded to its workers, which stop at once; the files they
leave are the resumable state above (rerun the same command).

Recording: ``RecordEpisode`` is subclassed to do less per step for the same files (:mod:`.recorder`).

Throughput (:mod:`.throughput`): after each chunk some of its kept episodes (``probe_episodes``: evenly spaced,
at least ``RAW_PROBE_MIN_STEPS`` steps) are replayed open loop in the same env (no expert, no recording) to time the
raw simulator step rate of that env and control mode; the summary prints the collection rate (every simulated
step, kept or discarded, over the chunk's whole span: env build, resets, expert, recording, writing) next to
it, both per CPU second of the worker (robust to other jobs on a shared machine) and per wall-clock second.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import BenchError, check_out_dir, ensure_dir
from ..grid.config import Grid, cell_key, check_sim_backend, load_grid
from ..runtime import forward_sigterm, objects_frozen_for_gc
from ..seeds import DEMO_SEED_END, DEMO_SEED_START
from .recorder import _json_written_at_close, _recorder_class
from .store import FORMAT, CellPaths, cell_hash, cell_paths, check_meta, collect_command
from .throughput import _probe_raw_rate, probe_episodes

#: Successful demonstrations per cell by default (docs/experts.md, "Default N").
DEFAULT_EPISODES = 50
DEFAULT_OUT = Path("data/demos")
#: Reward recorded with the demonstrations (see ``_run_chunk``).
REWARD_MODE = "sparse"
#: Successful episodes per chunk (the unit of resumption; one env build per chunk).
CHUNK_SIZE = 50
#: Give up on a cell after this many seeds without N successes: max(2 N + 20, N + chunk).
PROGRESS_FILE = "progress.json"

ProgressFn = Callable[[str, dict[str, Any]], None]


def max_seeds(n: int, chunk_size: int) -> int:
    return max(2 * n + 20, n + chunk_size)


@dataclass
class CellResult:
    cell: str
    status: str  # collected | skipped
    episodes: int = 0
    seeds_tried: int = 0
    discarded: int = 0
    steps: int = 0  # every simulated step (kept and discarded episodes)
    wall_s: float = 0.0  # collection wall time (raw-rate probes excluded)
    cpu_s: float = 0.0  # the same span in this process's CPU time
    raw_steps: int = 0
    raw_wall_s: float = 0.0
    raw_cpu_s: float = 0.0
    raw_reset_cpu_s: float = 0.0  # CPU time of the probes' resets
    raw_episodes: int = 0
    expert_s: float = 0.0  # CPU seconds in Expert.act
    warmup_cpu_s: float = 0.0  # the process's one-time env warm-up paid before this cell (not in cpu_s)
    discarded_seeds: list[int] = field(default_factory=list)

    @property
    def steps_per_s(self) -> float:
        """Collection rate per CPU second of the collecting process (see :func:`_probe_raw_rate`)."""
        return self.steps / self.cpu_s if self.cpu_s > 0 else 0.0

    @property
    def raw_steps_per_s(self) -> float:
        return self.raw_steps / self.raw_cpu_s if self.raw_cpu_s > 0 else 0.0

    @property
    def raw_episode_steps_per_s(self) -> float:
        """Raw rate with each probe episode's reset counted, as collection counts every episode's reset."""
        t = self.raw_cpu_s + self.raw_reset_cpu_s
        return self.raw_steps / t if t > 0 else 0.0

    @property
    def wall_steps_per_s(self) -> float:
        return self.steps / self.wall_s if self.wall_s > 0 else 0.0

    @property
    def raw_wall_steps_per_s(self) -> float:
        return self.raw_steps / self.raw_wall_s if self.raw_wall_s > 0 else 0.0


# ---- files ---------------------------------------------------------------------------------------------------


def _write_json_atomic(path: Path, data: Any) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2))
    os.replace(tmp, path)


def _new_progress(grid: Grid, agent: str, env: str, n: int, chunk_size: int) -> dict:
    return {
        "format": FORMAT,
        "cell": cell_key(agent, env),
        "cell_hash": cell_hash(grid, agent, env),
        "episodes": n,
        "chunk_size": chunk_size,
        "seed_start": DEMO_SEED_START,
        "chunks": [],
        "merging": False,
    }


def _check_progress(progress: Any, path: Path, grid: Grid, agent: str, env: str, n: int, chunk_size: int) -> dict:
    want = _new_progress(grid, agent, env, n, chunk_size)
    if not isinstance(progress, dict):
        raise BenchError("top level must be an object", path)
    for key in ("format", "cell", "cell_hash", "episodes", "chunk_size", "seed_start"):
        if progress.get(key) != want[key]:
            raise BenchError(
                f"partial collection made with {key}={progress.get(key)!r}, this run has {want[key]!r} "
                f"(rerun with the same settings or delete {path.parent})",
                path,
                key,
            )
    if not isinstance(progress.get("chunks"), list):
        raise BenchError("expected a list", path, "chunks")
    for i, ch in enumerate(progress["chunks"]):
        if not isinstance(ch, dict) or ch.get("index") != i:
            raise BenchError(f"chunk {i} out of order", path, f"chunks[{i}]")
        if ch.get("kept") and not (path.parent / f"chunk_{i:04d}.h5").exists():
            raise BenchError(
                f"chunk_{i:04d}.h5 is missing (delete {path.parent} to start the cell over)", path, f"chunks[{i}]"
            )
    return progress


def _load_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError as exc:
        raise BenchError(f"not UTF-8 text (byte {exc.start}: {exc.reason}); a foreign or damaged file?", path) from None
    except (OSError, json.JSONDecodeError, RecursionError) as exc:
        raise BenchError(f"unreadable JSON ({exc})", path) from None


def _progress_damage(path: Path) -> str | None:
    """Why ``progress.json`` cannot be read as JSON (not UTF-8, malformed), or None when it can."""
    try:
        json.loads(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError as exc:
        return f"not UTF-8 (byte {exc.start})"
    except (json.JSONDecodeError, RecursionError) as exc:
        return f"not JSON ({type(exc).__name__})"
    return None


def inspect_cell(grid: Grid, agent: str, env: str, out: Path, n: int, chunk_size: int) -> str:
    """``complete`` | ``resume`` | ``new`` | ``damaged`` (a ``progress.json`` that is not UTF-8 or not JSON:
    :func:`collect_cell` starts the cell over) for a cell, or a BenchError for anything this command must not
    touch."""
    paths = cell_paths(out, agent, env)
    progress_path = paths.partial / PROGRESS_FILE
    progress = None
    damaged = progress_path.is_file() and _progress_damage(progress_path) is not None
    if damaged:
        pass
    elif progress_path.exists():
        progress = _check_progress(_load_json(progress_path), progress_path, grid, agent, env, n, chunk_size)
    elif paths.partial.exists() and any(p.suffix in (".h5", ".json") for p in paths.partial.iterdir()):
        raise BenchError(f"partial folder without {PROGRESS_FILE}: not ours, or damaged; move it away", paths.partial)
    if paths.json.exists():
        if not paths.h5.exists():
            raise BenchError(f"JSON without its HDF5 {paths.h5.name}; move it away", paths.json)
        meta = check_meta(_load_json(paths.json), paths.json, grid, agent, env)
        _check_h5_matches(paths, meta)
        have = meta["modp"]["episodes"]
        if have != n:
            raise BenchError(
                f"complete with {have} episodes, --episodes asks for {n}: pass --episodes {have} "
                f"or move the pair away to recollect",
                paths.json,
                "modp.episodes",
            )
        return "complete"
    if paths.h5.exists() and not (progress and progress.get("merging")):
        raise BenchError(
            f"HDF5 without its JSON (not from an interrupted collect of this cell); move it away and run: "
            f"{collect_command(agent, env, out)}",
            paths.h5,
        )
    return "resume" if progress else "damaged" if damaged else "new"


def _check_h5_matches(paths: CellPaths, meta: dict) -> None:
    import h5py

    try:
        with h5py.File(paths.h5, "r") as f:
            names = set(f.keys())
    except OSError as exc:
        raise BenchError(f"cannot read HDF5 ({exc}); truncated or not HDF5", paths.h5) from None
    want = {f"traj_{ep['episode_id']}" for ep in meta["episodes"]}
    if names != want:
        missing = sorted(want - names)
        raise BenchError(
            f"{len(names)} trajectories, {paths.json.name} lists {len(want)}"
            + (f" ({missing[0]} missing)" if missing else ""),
            paths.h5,
            missing[0] if missing else "traj_*",
        )


# ---- the recorder --------------------------------------------------------------------------------------------


_PROCESS_WARMED = False


def _warm_up_process(grid: Grid, agent: str, env: str) -> float:
    """Build, reset and close one env of the cell before this process's first timed chunk; its CPU seconds.

    The first env a process builds pays SAPIEN's one-time renderer and mesh-cache set-up (0.35-0.8 CPU s here,
    against ~0.1 s for every later build). Like the imports it is a per-process cost, paid once by a worker for
    all its cells, so it stays outside every cell's timed span (and is reported as ``process_warmup_cpu_s``).
    The throwaway env is its own scene: the chunks' trajectories are byte-identical with or without it (tested).
    """
    global _PROCESS_WARMED
    if _PROCESS_WARMED:
        return 0.0
    from ..grid.make import make_cell_env

    c0 = time.process_time()
    e = make_cell_env(grid, agent, env, reward_mode=REWARD_MODE)
    e.reset(seed=DEMO_SEED_START)
    e.close()
    _PROCESS_WARMED = True
    return time.process_time() - c0


@objects_frozen_for_gc()
def _run_chunk(
    grid: Grid,
    agent: str,
    env: str,
    paths: CellPaths,
    index: int,
    seeds: range,
    needed: int,
    on_episode: Callable[[bool], None],
) -> dict:
    """Collect one chunk in a fresh env, imports frozen for gc; returns its progress record (files renamed in place)."""
    # Imports are a per-process cost (a worker pays them once for all its cells), so they stay outside the
    # timed span; ``git`` is the one RecordEpisode imports lazily (``get_commit_info`` in its constructor).
    import git  # noqa: F401

    from ..experts import expert_for
    from ..experts.core import run_episode
    from ..grid.make import make_cell_env

    t0, c0 = time.perf_counter(), time.process_time()
    stem = f"chunk_{index:04d}"
    for suffix in (".tmp.h5", ".tmp.json"):
        (paths.partial / f"{stem}{suffix}").unlink(missing_ok=True)
    # Sparse reward (the success flag): the dense shaping terms cost ~10% of a step and imitation never reads
    # them; observations, dynamics and the success test are the env's own.
    base = make_cell_env(grid, agent, env, reward_mode=REWARD_MODE)
    rec = _recorder_class()(
        base,
        output_dir=str(paths.partial),
        trajectory_name=f"{stem}.tmp",
        save_video=False,
        save_on_reset=False,
        record_reward=True,
        source_type="scripted",
        source_desc="modp-bench scripted expert with privileged state (modp_bench.experts)",
    )
    expert = expert_for(grid, agent, env)
    build_cpu = time.process_time() - c0
    kept, discarded, steps, tried, expert_s, flush_cpu = [], [], 0, 0, 0.0, 0.0
    kept_actions: list[tuple[int, list[np.ndarray]]] = []
    with _json_written_at_close():
        for seed in seeds:
            if len(kept) >= needed:
                break
            res = run_episode(rec, expert, seed)
            c = time.process_time()
            rec.flush_trajectory(save=res.success)
            flush_cpu += time.process_time() - c
            tried += 1
            steps += res.steps
            expert_s += res.expert_s
            (kept if res.success else discarded).append(seed)
            if res.success:
                kept_actions.append((seed, res.actions))
            on_episode(res.success)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    probes = probe_episodes(kept_actions)

    raw_steps, raw_wall, raw_cpu, raw_reset_cpu = _probe_raw_rate(rec.env, probes)
    t1, c1 = time.perf_counter(), time.process_time()
    rec.close()  # writes and closes the chunk files and the env
    os.replace(paths.partial / f"{stem}.tmp.h5", paths.partial / f"{stem}.h5")
    os.replace(paths.partial / f"{stem}.tmp.json", paths.partial / f"{stem}.json")
    wall, cpu = wall + time.perf_counter() - t1, cpu + time.process_time() - c1
    return {
        "index": index,
        "seeds": [seeds.start, seeds.start + tried],
        "kept": kept,
        "discarded": discarded,
        "steps": steps,
        "wall_s": round(wall, 4),
        "cpu_s": round(cpu, 4),
        "expert_cpu_s": round(expert_s, 4),
        "build_cpu_s": round(build_cpu, 4),
        "flush_cpu_s": round(flush_cpu, 4),
        "raw_steps": raw_steps,
        "raw_wall_s": round(raw_wall, 4),
        "raw_cpu_s": round(raw_cpu, 4),
        "raw_reset_cpu_s": round(raw_reset_cpu, 4),
        "raw_episodes": len(probes),
    }


def collect_cell(
    grid_path: str | None,
    agent: str,
    env: str,
    n: int,
    out: str,
    chunk_size: int = CHUNK_SIZE,
    report: ProgressFn | None = None,
    stop_after_chunks: int | None = None,
) -> CellResult:
    """Collect (or finish) one cell. ``report(cell, info)`` gets progress; ``stop_after_chunks`` is a test hook
    that raises ``KeyboardInterrupt`` after that many chunks, as a kill would stop the process."""
    from ..runtime import configure

    configure()
    from ..experts.core import quiet_maniskill

    quiet_maniskill()
    grid = load_grid(grid_path)
    out_p = Path(out)
    key = cell_key(agent, env)
    state = inspect_cell(grid, agent, env, out_p, n, chunk_size)
    paths = cell_paths(out_p, agent, env)
    if state == "complete":
        if paths.partial.exists():  # killed after the commit, before the clean-up
            shutil.rmtree(paths.partial)
        return CellResult(cell=key, status="skipped", episodes=n)
    ensure_dir(paths.partial, "--out")
    progress_path = paths.partial / PROGRESS_FILE
    if state == "damaged" and report:
        why = _progress_damage(progress_path) or "unreadable"
        report(key, {"note": f"damaged {PROGRESS_FILE} in {paths.partial.name} ({why}): starting the cell over"})
    if state in ("new", "damaged"):  # the chunk files of a damaged progress are dropped below (none recorded)
        progress = _new_progress(grid, agent, env, n, chunk_size)
        _write_json_atomic(progress_path, progress)
    else:
        progress = _load_json(progress_path)
    for stale in paths.partial.glob("*.tmp.*"):
        stale.unlink()
    recovered = drop_damaged_chunks(paths.partial, progress)
    if recovered:
        _write_json_atomic(progress_path, progress)
        if report:
            report(key, {"note": f"dropped {recovered} damaged chunk(s) of {paths.partial.name}; re-collecting"})
    for stale in paths.partial.glob("chunk_*.h5"):  # renamed but not yet recorded in progress.json
        if int(stale.stem.split("_")[1]) >= len(progress["chunks"]):
            stale.unlink()
            stale.with_suffix(".json").unlink(missing_ok=True)

    def totals() -> tuple[int, int]:
        return (sum(len(c["kept"]) for c in progress["chunks"]), sum(len(c["discarded"]) for c in progress["chunks"]))

    kept, disc = totals()
    live = {"kept": kept, "discarded": disc}
    if report:
        report(key, {"total": n, **live})

    def on_episode(success: bool) -> None:
        live["kept" if success else "discarded"] += 1
        if report:
            report(key, {"total": n, **live})

    if kept < n:
        progress["warmup_cpu_s"] = progress.get("warmup_cpu_s", 0.0) + round(_warm_up_process(grid, agent, env), 4)
    done_chunks = 0
    while kept < n:
        tried = sum(c["seeds"][1] - c["seeds"][0] for c in progress["chunks"])
        if tried >= max_seeds(n, chunk_size):
            raise BenchError(
                f"the expert succeeded on only {kept} of {tried} demo seeds (need {n}); see docs/experts.md",
                grid.source,
                f"cell {key}",
            )
        index = len(progress["chunks"])
        start = progress["chunks"][-1]["seeds"][1] if progress["chunks"] else DEMO_SEED_START
        stop = min(start + max_seeds(n, chunk_size) - tried, DEMO_SEED_END + 1)
        if stop <= start:
            raise BenchError("demonstration seed range exhausted", grid.source, f"cell {key}")
        want = min(chunk_size, n - kept)
        record = _run_chunk(grid, agent, env, paths, index, range(start, stop), want, on_episode)
        progress["chunks"].append(record)
        _write_json_atomic(progress_path, progress)
        kept, disc = totals()
        done_chunks += 1
        if stop_after_chunks is not None and done_chunks >= stop_after_chunks and kept < n:
            raise KeyboardInterrupt(f"test hook: stopped {key} after {done_chunks} chunk(s)")

    progress["merging"] = True
    _write_json_atomic(progress_path, progress)
    result = _commit(grid, agent, env, paths, progress)
    if report:
        report(key, {"total": n, "kept": kept, "discarded": disc, "done": True})
    return result


def _chunk_ok(partial: Path, chunk: dict) -> bool:
    """Chunk files that hold what ``progress.json`` recorded: a readable HDF5 with one trajectory per kept
    episode and a JSON listing them."""
    import h5py

    stem = f"chunk_{chunk['index']:04d}"
    try:
        with h5py.File(partial / f"{stem}.h5", "r") as f:
            n_h5 = sum(1 for k in f.keys() if k.startswith("traj_"))
        meta = json.loads((partial / f"{stem}.json").read_text(encoding="utf-8"))
    except (OSError, ValueError, UnicodeDecodeError):
        return False
    return n_h5 == len(chunk["kept"]) and len(meta.get("episodes", [])) == len(chunk["kept"])


def drop_damaged_chunks(partial: Path, progress: dict) -> int:
    """Truncate ``progress`` at its first damaged chunk (a kill or a full disk mid-write) and delete that chunk's
    and every later chunk's files, so the rerun collects the same seeds again and the result equals an
    uninterrupted collection; returns how many chunks were dropped."""
    chunks = progress["chunks"]
    bad = next((i for i, c in enumerate(chunks) if c["kept"] and not _chunk_ok(partial, c)), None)
    if bad is None:
        return 0
    for c in chunks[bad:]:
        for suffix in (".h5", ".json"):
            (partial / f"chunk_{c['index']:04d}{suffix}").unlink(missing_ok=True)
    dropped = len(chunks) - bad
    del chunks[bad:]
    progress.pop("merging", None)
    return dropped


def _commit(grid: Grid, agent: str, env: str, paths: CellPaths, progress: dict) -> CellResult:
    from mani_skill.trajectory.merge_trajectory import merge_trajectories

    from ..provenance import collect as provenance

    chunks = [paths.partial / f"chunk_{c['index']:04d}.h5" for c in progress["chunks"] if c["kept"]]
    for p in (paths.tmp_h5, paths.tmp_json):
        p.unlink(missing_ok=True)
    merge_trajectories(str(paths.tmp_h5), [str(c) for c in chunks])
    meta = json.loads(paths.tmp_json.read_text())
    res = CellResult(cell=cell_key(agent, env), status="collected")
    for c in progress["chunks"]:
        res.seeds_tried += c["seeds"][1] - c["seeds"][0]
        res.discarded += len(c["discarded"])
        res.discarded_seeds += c["discarded"]
        res.steps += c["steps"]
        res.wall_s += c["wall_s"]
        res.cpu_s += c["cpu_s"]
        res.expert_s += c["expert_cpu_s"]
        res.raw_steps += c["raw_steps"]
        res.raw_wall_s += c["raw_wall_s"]
        res.raw_cpu_s += c["raw_cpu_s"]
        res.raw_reset_cpu_s += c["raw_reset_cpu_s"]
        res.raw_episodes += c["raw_episodes"]
    res.warmup_cpu_s = float(progress.get("warmup_cpu_s", 0.0))
    res.episodes = len(meta["episodes"])
    spec = grid.envs[env]
    meta["modp"] = {
        "format": FORMAT,
        "complete": True,
        "cell": cell_key(agent, env),
        "agent": agent,
        "env": env,
        "robot_uid": grid.agents[agent].robot_uid,
        "env_id": spec.env_id,
        "control_mode": grid.control_mode,
        "max_episode_steps": spec.max_episode_steps,
        "grid_name": grid.name,
        "grid_hash": grid.hash(),
        "cell_hash": cell_hash(grid, agent, env),
        "episodes": res.episodes,
        "seed_start": progress["seed_start"],
        "chunk_size": progress["chunk_size"],
        "seeds_tried": res.seeds_tried,
        "discarded": res.discarded,
        "discarded_seeds": res.discarded_seeds,
        "timing": {
            "steps": res.steps,
            "wall_s": round(res.wall_s, 3),
            "cpu_s": round(res.cpu_s, 3),
            "steps_per_cpu_s": round(res.steps_per_s, 1),
            "raw_steps_per_cpu_s": round(res.raw_steps_per_s, 1),
            "raw_steps_per_cpu_s_with_resets": round(res.raw_episode_steps_per_s, 1),
            "steps_per_wall_s": round(res.wall_steps_per_s, 1),
            "raw_steps_per_wall_s": round(res.raw_wall_steps_per_s, 1),
            "expert_cpu_s": round(res.expert_s, 3),
            "build_cpu_s": round(sum(c["build_cpu_s"] for c in progress["chunks"]), 3),
            "flush_cpu_s": round(sum(c["flush_cpu_s"] for c in progress["chunks"]), 3),
            "process_warmup_cpu_s": round(res.warmup_cpu_s, 3),
        },
        "provenance": provenance(),
    }
    paths.tmp_json.write_text(json.dumps(meta, indent=2))
    os.replace(paths.tmp_h5, paths.h5)
    os.replace(paths.tmp_json, paths.json)  # the completion marker goes last
    shutil.rmtree(paths.partial)
    return res


# ---- the command ---------------------------------------------------------------------------------------------


def _worker(args: tuple) -> CellResult:
    grid_path, agent, env, n, out, chunk_size, queue = args

    def report(cell: str, info: dict) -> None:
        queue.put((cell, info))

    return collect_cell(grid_path, agent, env, n, out, chunk_size, report)


def collect_cmd(
    cells: str = "all",
    episodes: int | None = None,
    workers: int = 1,
    out: Path | None = None,
    grid_path: Path | None = None,
    chunk_size: int = CHUNK_SIZE,
    console: Any = None,
) -> list[CellResult]:
    """Collect ``episodes`` successful demonstrations for every selected cell (see the module docstring)."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    console = console or Console(stderr=True)
    grid = load_grid(grid_path)
    n = DEFAULT_EPISODES if episodes is None else int(episodes)
    if n <= 0:
        raise BenchError("must be positive", None, "--episodes")
    if workers <= 0:
        raise BenchError("must be positive", None, "--workers")
    if chunk_size <= 0:
        raise BenchError("must be positive", None, "chunk_size")
    out = Path(out) if out is not None else DEFAULT_OUT
    selected = grid.parse_cells(cells)
    check_out_dir(out, "--out")
    # Check every cell before any work: a foreign or damaged file stops the command with nothing written.
    states = {c: inspect_cell(grid, c[0], c[1], out, n, chunk_size) for c in selected}
    todo = [c for c in selected if states[c] != "complete"]
    results: dict[str, CellResult] = {
        cell_key(*c): CellResult(cell=cell_key(*c), status="skipped", episodes=n) for c in selected if c not in todo
    }
    if todo:
        check_sim_backend(grid)
    ensure_dir(out, "--out")
    gp = str(grid_path) if grid_path is not None else None
    if results:
        console.print(f"{len(results)} cell(s) already complete in {out}: skipped")
    columns = (
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[note]}"),
        TimeElapsedColumn(),
    )
    # Two redraws a second: with --workers 1 the bar's refresh thread shares the collecting process, and at
    # rich's default 10 Hz it cost ~4 % of a chunk's CPU time in a terminal.
    with Progress(*columns, console=console, transient=False, refresh_per_second=2) as bar:
        overall = bar.add_task(f"collect {len(todo)} cell(s)", total=len(todo) * n, note="")
        tasks: dict[str, Any] = {}
        done: dict[str, int] = {}

        def report(cell: str, info: dict) -> None:
            if "note" in info:
                console.print(f"{cell}: {info['note']}")
                return
            if cell not in tasks:
                tasks[cell] = bar.add_task(f"  {cell}", total=info["total"], note="")
            bar.update(tasks[cell], completed=info["kept"], note=f"discarded {info['discarded']}")
            done[cell] = info["kept"]
            bar.update(overall, completed=sum(done.values()))
            if info.get("done"):
                bar.remove_task(tasks[cell])

        if workers == 1 or len(todo) <= 1:
            for a, e in todo:
                results[cell_key(a, e)] = collect_cell(gp, a, e, n, str(out), chunk_size, report)
        else:
            import multiprocessing as mp

            ctx = mp.get_context("spawn")
            with ctx.Manager() as manager:
                queue = manager.Queue()
                pool = ProcessPoolExecutor(max_workers=min(workers, len(todo)), mp_context=ctx)
                with pool, forward_sigterm(pool, console, "collect"):
                    futures = {
                        pool.submit(_worker, (gp, a, e, n, str(out), chunk_size, queue)): (a, e) for a, e in todo
                    }
                    pending = set(futures)
                    while pending:
                        while not queue.empty():
                            report(*queue.get())
                        finished = [f for f in pending if f.done()]
                        for f in finished:
                            pending.discard(f)
                            res = f.result()  # re-raises a worker's BenchError
                            results[res.cell] = res
                        if pending:
                            time.sleep(0.2)
                    while not queue.empty():
                        report(*queue.get())
    ordered = [results[cell_key(*c)] for c in selected]
    _print_summary(console, ordered, n, out)
    return ordered


def _print_summary(console: Any, results: list[CellResult], n: int, out: Path) -> None:
    from rich.table import Table

    table = Table(title=f"demonstrations in {out} ({n} per cell); rates in env steps per CPU second of a worker")
    cols = ("cell", "status", "kept", "discarded", "steps", "collect", "raw step", "ratio", "raw +reset", "ratio")
    for col in cols:
        table.add_column(col, justify="right" if col not in ("cell", "status") else "left")
    done = [r for r in results if r.status == "collected"]
    for r in results:
        if r.status != "collected":
            table.add_row(r.cell, r.status, str(r.episodes), *[""] * 7)
            continue
        table.add_row(
            r.cell,
            r.status,
            str(r.episodes),
            str(r.discarded),
            str(r.steps),
            f"{r.steps_per_s:.0f}",
            f"{r.raw_steps_per_s:.0f}",
            f"{r.steps_per_s / r.raw_steps_per_s:.0%}" if r.raw_steps_per_s else "",
            f"{r.raw_episode_steps_per_s:.0f}",
            f"{r.steps_per_s / r.raw_episode_steps_per_s:.0%}" if r.raw_episode_steps_per_s else "",
        )
    console.print(table)
    if done and sum(r.raw_cpu_s for r in done) > 0:
        tot = CellResult(cell="all", status="collected")
        for r in done:
            for f in ("steps", "wall_s", "cpu_s", "raw_steps", "raw_wall_s", "raw_cpu_s", "raw_reset_cpu_s"):
                setattr(tot, f, getattr(tot, f) + getattr(r, f))
        coll = tot.steps_per_s
        console.print(
            f"collection throughput {coll:.0f} env steps per CPU second vs the raw simulator on the same envs and "
            f"control mode in this run: {tot.raw_steps_per_s:.0f} (env.step alone) = {coll / tot.raw_steps_per_s:.0%}, "
            f"{tot.raw_episode_steps_per_s:.0f} (resets included) = {coll / tot.raw_episode_steps_per_s:.0%}; "
            f"wall clock per worker {tot.wall_steps_per_s:.0f} vs {tot.raw_wall_steps_per_s:.0f} steps/s "
            f"(swings with the machine's load)"
        )
        warm = sum(r.warmup_cpu_s for r in done)
        if warm:
            console.print(
                f"one-time env warm-up of the worker process(es): {warm:.2f} CPU s, before the first cell "
                "(per process, like the imports; not in the collection rate)"
            )


__all__ = ["CHUNK_SIZE", "DEFAULT_EPISODES", "DEFAULT_OUT", "CellResult", "collect_cell", "collect_cmd", "inspect_cell"]
