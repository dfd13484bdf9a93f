"""``modp-bench experts``: run the scripted expert in each cell and write ``experts.md`` / ``experts.csv``.

The expert runs on the **evaluation seeds** (``EVAL_SEED_START + i``, :func:`modp_bench.seeds.eval_seeds`): the
exact episodes every policy is judged on, so the table shows that each of them is solvable through the same
env, control mode, episode limit and success test (docs/experts.md, "Seeds"). Episodes stop at the first
success, as in collection.

Resumable: every finished cell is appended to ``<out>/experts.partial.json`` (keyed by grid hash, episodes and
commit); a rerun skips those cells, and the partial file is removed once the tables are written.
"""

from __future__ import annotations

import csv
import io
import json
import os
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import BenchError, ensure_dir
from ..grid.config import cell_key, check_sim_backend, load_grid
from ..runtime import forward_sigterm
from ..seeds import eval_seeds

BAR = 0.9  # required success rate per cell (docs/experts.md)
PARTIAL = "experts.partial.json"


@dataclass
class CellStats:
    cell: str
    agent: str
    env: str
    robot_uid: str
    env_id: str
    episodes: int
    successes: int
    mean_steps: float  # over successful episodes
    max_steps: int
    wall_per_episode_s: float
    steps_per_s: float  # env steps / wall time (reset, expert and simulation together)
    expert_ms_per_step: float  # CPU time of Expert.act
    failed_seeds: list[int]

    @property
    def success_rate(self) -> float:
        return self.successes / self.episodes if self.episodes else 0.0


def run_cell(grid_path: str | None, agent: str, env: str, episodes: int, queue: Any = None) -> CellStats:
    """Run the cell's expert on the first ``episodes`` evaluation seeds in one env."""
    from ..runtime import configure

    configure()
    from ..grid.make import make_cell_env
    from . import expert_for
    from .core import quiet_maniskill, run_episode

    quiet_maniskill()
    grid = load_grid(grid_path)
    expert = expert_for(grid, agent, env)
    e = make_cell_env(grid, agent, env)
    results = []
    try:
        for i, seed in enumerate(eval_seeds(episodes)):
            results.append(run_episode(e, expert, seed))
            if queue is not None:
                queue.put((cell_key(agent, env), i + 1, sum(r.success for r in results)))
    finally:
        e.close()
    ok = [r.steps for r in results if r.success]
    steps = sum(r.steps for r in results)
    wall = sum(r.wall_s for r in results)
    return CellStats(
        cell=cell_key(agent, env),
        agent=agent,
        env=env,
        robot_uid=grid.agents[agent].robot_uid,
        env_id=grid.envs[env].env_id,
        episodes=len(results),
        successes=len(ok),
        mean_steps=float(np.mean(ok)) if ok else float("nan"),
        max_steps=int(max(ok)) if ok else 0,
        wall_per_episode_s=wall / len(results),
        steps_per_s=steps / wall if wall > 0 else 0.0,
        expert_ms_per_step=1000 * sum(r.expert_s for r in results) / steps if steps else 0.0,
        failed_seeds=[r.seed for r in results if not r.success],
    )


def _worker(args: tuple) -> CellStats:
    return run_cell(*args)


def _load_partial(path: Path, key: dict) -> dict[str, CellStats]:
    if not path.exists():
        return {}
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return {}
    if not isinstance(data, dict) or data.get("key") != key:
        return {}  # another grid, episode count or commit: start over
    return {c["cell"]: CellStats(**c) for c in data.get("cells", [])}


def _save_partial(path: Path, key: dict, stats: dict[str, CellStats]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps({"key": key, "cells": [asdict(s) for s in stats.values()]}, indent=1))
    os.replace(tmp, path)


def experts_cmd(
    cells: str = "all",
    episodes: int = 50,
    out: Path = Path("results"),
    workers: int = 1,
    grid_path: Path | None = None,
    console: Any = None,
) -> list[CellStats]:
    """Run the experts over ``cells`` and write ``<out>/experts.md`` and ``<out>/experts.csv``."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from ..provenance import collect as provenance
    from ..provenance import git_commit

    console = console or Console(stderr=True)
    if episodes <= 0:
        raise BenchError("must be positive", None, "--episodes")
    if workers <= 0:
        raise BenchError("must be positive", None, "--workers")
    grid = load_grid(grid_path)
    selected = grid.parse_cells(cells)
    from . import expert_for

    for a, e in selected:  # every selected cell needs an expert before anything runs
        expert_for(grid, a, e)
    out = Path(out)
    check_sim_backend(grid)
    ensure_dir(out, "--out")
    prov = provenance()
    key = {"grid_hash": grid.hash(), "episodes": episodes, "commit": git_commit()}
    partial = out / PARTIAL
    stats = {k: v for k, v in _load_partial(partial, key).items() if k in {cell_key(*c) for c in selected}}
    todo = [c for c in selected if cell_key(*c) not in stats]
    if stats:
        console.print(f"resuming: {len(stats)} cell(s) already done ({partial})")
    gp = str(grid_path) if grid_path is not None else None
    t0 = time.perf_counter()
    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[note]}"))
    with Progress(*columns, TimeElapsedColumn(), console=console) as bar:
        overall = bar.add_task(f"experts: {len(todo)} cell(s) x {episodes} episodes", total=len(todo), note="")
        live: dict[str, Any] = {}

        def on_episode(cell: str, done: int, ok: int) -> None:
            if cell not in live:
                live[cell] = bar.add_task(f"  {cell}", total=episodes, note="")
            bar.update(live[cell], completed=done, note=f"success {ok}/{done}")

        def finish(s: CellStats) -> None:
            stats[s.cell] = s
            _save_partial(partial, key, stats)
            if s.cell in live:
                bar.remove_task(live.pop(s.cell))
            bar.advance(overall)

        if workers == 1 or len(todo) <= 1:

            class _Direct:
                def put(self, item: tuple) -> None:
                    on_episode(*item)

            for a, e in todo:
                finish(run_cell(gp, a, e, episodes, _Direct()))
        else:
            import multiprocessing as mp

            ctx = mp.get_context("spawn")
            with ctx.Manager() as manager:
                queue = manager.Queue()
                pool = ProcessPoolExecutor(max_workers=min(workers, len(todo)), mp_context=ctx)
                with pool, forward_sigterm(pool, console, "experts"):
                    pending = {pool.submit(_worker, (gp, a, e, episodes, queue)) for a, e in todo}
                    while pending:
                        while not queue.empty():
                            on_episode(*queue.get())
                        for f in [f for f in pending if f.done()]:
                            pending.discard(f)
                            finish(f.result())
                        time.sleep(0.2)
                    while not queue.empty():
                        on_episode(*queue.get())
    ordered = [stats[cell_key(*c)] for c in selected]
    wall = time.perf_counter() - t0
    write_tables(ordered, out, prov, episodes, grid.hash(), wall, workers)
    partial.unlink(missing_ok=True)
    _print(console, ordered)
    return ordered


def _fmt(x: float, digits: int = 1) -> str:
    return "—" if x != x else f"{x:.{digits}f}"  # NaN (no success) as a dash


def write_tables(
    stats: list[CellStats], out: Path, prov: dict, episodes: int, grid_hash: str, wall_s: float, workers: int
) -> None:
    """``experts.csv`` (one row per cell) and ``experts.md`` (the same table, the bar, provenance)."""
    from ..provenance import markdown_footer

    cols = [
        "cell",
        "robot_uid",
        "env_id",
        "episodes",
        "successes",
        "success_rate",
        "mean_steps_to_success",
        "max_steps_to_success",
        "wall_s_per_episode",
        "env_steps_per_s",
        "expert_ms_per_step",
        "failed_seeds",
    ]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for s in stats:
        w.writerow(
            [
                s.cell,
                s.robot_uid,
                s.env_id,
                s.episodes,
                s.successes,
                f"{s.success_rate:.3f}",
                _fmt(s.mean_steps, 2) if s.successes else "",
                s.max_steps if s.successes else "",
                f"{s.wall_per_episode_s:.3f}",
                f"{s.steps_per_s:.1f}",
                f"{s.expert_ms_per_step:.2f}",
                " ".join(str(x) for x in s.failed_seeds),
            ]
        )
    (out / "experts.csv").write_text(buf.getvalue())

    passed = sum(s.success_rate >= BAR for s in stats)
    lines = [
        "# Scripted experts: success per cell",
        "",
        f"Each cell's expert (modp_bench/experts, docs/experts.md) ran {episodes} episodes on the evaluation seeds "
        f"{eval_seeds(episodes).start}..{eval_seeds(episodes).stop - 1} (the seeds every policy is judged on), "
        f'through the grid env (grid hash `{grid_hash}`): control mode, episode limit and `info["success"]` as '
        "for the policies; an episode stops at its first success.",
        "",
        f"**{passed}/{len(stats)} cells reach the bar of {BAR:.0%} success.** "
        f"Wall time {wall_s / 60:.1f} min with {workers} worker(s) on a shared 2-core CPU.",
        "",
        "| cell | robot | env | success | mean steps | max steps | s / episode | env steps/s | expert ms/step |",
        "|---|---|---|---:|---:|---:|---:|---:|---:|",
    ]
    for s in stats:
        mark = "" if s.success_rate >= BAR else " ✗"
        lines.append(
            f"| {s.cell} | {s.robot_uid} | {s.env_id} | {s.successes}/{s.episodes} ({s.success_rate:.0%}){mark} | "
            f"{_fmt(s.mean_steps)} | {s.max_steps if s.successes else '—'} | {s.wall_per_episode_s:.2f} | "
            f"{s.steps_per_s:.0f} | {s.expert_ms_per_step:.2f} |"
        )
    failed = [s for s in stats if s.failed_seeds]
    if failed:
        lines += ["", "Failed seeds: " + "; ".join(f"{s.cell}: {', '.join(map(str, s.failed_seeds))}" for s in failed)]
    lines += [
        "",
        "Steps/s are wall clock and include resets and the expert's own compute (*expert ms/step*, CPU time of",
        "`Expert.act`); wall-clock rates vary with the load of the shared machine.",
        markdown_footer(prov),
    ]
    (out / "experts.md").write_text("\n".join(lines))


def _print(console: Any, stats: list[CellStats]) -> None:
    from rich.table import Table

    t = Table(title="scripted experts (evaluation seeds)")
    for col in ("cell", "success", "mean steps", "max steps", "s/episode", "steps/s"):
        t.add_column(col, justify="left" if col == "cell" else "right")
    for s in stats:
        style = None if s.success_rate >= BAR else "red"
        t.add_row(
            s.cell,
            f"{s.successes}/{s.episodes}",
            _fmt(s.mean_steps),
            str(s.max_steps),
            f"{s.wall_per_episode_s:.2f}",
            f"{s.steps_per_s:.0f}",
            style=style,
        )
    console.print(t)
