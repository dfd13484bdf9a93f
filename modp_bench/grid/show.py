"""``modp-bench grid [--check] [--json]``: the agent x environment grid, per-cell dims, and a build check.

Without ``--check`` every selected cell is built once and reset to measure its observation split and action
dim (``--no-dims`` skips the simulator). ``--check`` also steps each cell ``--steps`` times with random actions
and verifies: finite observations, the agent part's size depends only on the agent and the env part's only on
the env (the contract of docs/architecture.md), and ``info["success"]`` exists. Exit status 1 if a cell fails.
"""

from __future__ import annotations

import json
import logging
import math
import time
import traceback
import warnings
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from ..runtime import configure
from .config import Grid, cell_key, load_grid


def _quiet() -> None:
    """ManiSkill logs a warning per env build (no CUDA render device, missing initial poses): hide them."""
    from mani_skill import logger

    logger.setLevel(logging.ERROR)
    warnings.filterwarnings("ignore", module="gymnasium")
    warnings.filterwarnings("ignore", category=UserWarning, module="mani_skill")


def agent_rows(grid: Grid) -> list[dict[str, Any]]:
    """One dict per agent: id, robot uid, family, domain, description, narrowed joints (fraction kept)."""
    from .agents import narrowing

    rows = []
    for a in grid.agents.values():
        frac = narrowing(a)
        rows.append(
            {
                "id": a.id,
                "robot_uid": a.robot_uid,
                "base_uid": a.base_uid,
                "family": a.family,
                "domain": a.domain,
                "description": a.description,
                "joint_limits": {k: list(v) for k, v in a.joint_limits.items()},
                "range_kept": {k: (None if math.isnan(v) else round(v, 3)) for k, v in frac.items()},
            }
        )
    return rows


def env_rows(grid: Grid) -> list[dict[str, Any]]:
    return [
        {
            "id": e.id,
            "env_id": e.env_id,
            "domain": e.domain,
            "max_episode_steps": e.max_episode_steps,
            "kwargs": e.kwargs,
            "description": e.description,
        }
        for e in grid.envs.values()
    ]


def check_cell(grid: Grid, agent: str, env: str, steps: int) -> dict[str, Any]:
    """Build, reset and step one cell; return its dims, layout, ``ok``, ``seconds`` and ``error``."""
    import numpy as np

    from .make import make_cell_env, measure_cell, split_obs

    t0 = time.perf_counter()
    out: dict[str, Any] = {"ok": False, "error": None}
    e = None
    try:
        e = make_cell_env(grid, agent, env)
        obs, _ = e.reset(seed=0)
        out.update(measure_cell(e, obs))
        e.action_space.seed(0)
        for _ in range(steps):
            obs, reward, terminated, truncated, info = e.step(e.action_space.sample())
            a_vec, e_vec = split_obs(obs)
            if a_vec.size != out["agent_obs"] or e_vec.size != out["env_obs"]:
                raise RuntimeError("observation size changed between steps")
            if not (np.isfinite(a_vec).all() and np.isfinite(e_vec).all()):
                raise RuntimeError("non-finite observation")
            if "success" not in info:
                raise RuntimeError("info has no 'success'")
            if not np.isfinite(float(np.asarray(reward).reshape(-1)[0])):
                raise RuntimeError("non-finite reward")
        out["ok"] = True
    except Exception as exc:  # noqa: BLE001 - a failing cell is reported, the others still run
        if exc.__class__.__name__ == "BenchError":
            raise
        frame = traceback.extract_tb(exc.__traceback__)[-1]
        out["error"] = f"{type(exc).__name__}: {exc} ({Path(frame.filename).name}:{frame.lineno})"
    finally:
        if e is not None:
            e.close()
    out["seconds"] = round(time.perf_counter() - t0, 2)
    return out


def consistency_errors(grid: Grid, cells: dict[str, dict[str, Any]]) -> dict[str, str]:
    """Cells whose agent part differs from the same agent's elsewhere, or env part from the same env's."""
    errors: dict[str, str] = {}
    for part, idx, name in (("agent_obs", 0, "agent"), ("env_obs", 1, "env")):
        by: dict[str, dict[int, list[str]]] = {}
        for key, c in cells.items():
            if part in c:
                by.setdefault(key.split(":")[idx], {}).setdefault(c[part], []).append(key)
        for item, sizes in by.items():
            if len(sizes) > 1:
                msg = f"{name} {item} has {part} sizes " + ", ".join(f"{s} in {','.join(k)}" for s, k in sizes.items())
                for keys in sizes.values():
                    for k in keys:
                        errors[k] = msg
    return errors


def _fmt_limits(row: dict[str, Any]) -> str:
    if not row["joint_limits"]:
        return "stock" if row["base_uid"] else "-"
    parts = []
    for j, (lo, hi) in row["joint_limits"].items():
        kept = row["range_kept"].get(j)
        parts.append(f"{j.replace('_joint', '')} [{lo:g}, {hi:g}]" + (f" {kept:.0%}" if kept else ""))
    return "\n".join(parts)


def _layout_str(entries: list) -> str:
    return " + ".join(f"{k}({n})" for k, n in entries)


def show_grid(
    grid_path: str | Path | None,
    check: bool = False,
    as_json: bool = False,
    cells: str = "all",
    steps: int = 5,
    dims: bool = True,
) -> int:
    """Print the grid (rich tables, or JSON with ``as_json``); exit status 1 if ``check`` finds a failing cell."""
    configure()
    grid = load_grid(grid_path)
    selected = grid.parse_cells(cells)
    if steps < 0:
        from ..errors import BenchError

        raise BenchError("must be >= 0", None, "--steps")
    console = Console(stderr=as_json)
    agents, envs = agent_rows(grid), env_rows(grid)
    results: dict[str, dict[str, Any]] = {}
    if check or dims:
        _quiet()
        from .make import cell_info

        with Progress(
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            console=Console(stderr=True),
            transient=True,
        ) as progress:
            task = progress.add_task("checking cells" if check else "measuring cells", total=len(selected))
            for a, e in selected:
                key = cell_key(a, e)
                progress.update(task, description=f"{'checking' if check else 'measuring'} {key}")
                if check:
                    results[key] = check_cell(grid, a, e, steps)
                else:
                    results[key] = cell_info(grid, a, e)
                progress.advance(task)
    inconsistent = consistency_errors(grid, results)
    for key, msg in inconsistent.items():
        results[key]["ok"] = False
        results[key]["error"] = "; ".join(x for x in (results[key].get("error"), msg) if x)
    n_fail = sum(1 for r in results.values() if not r.get("ok")) if check else len(inconsistent)

    if as_json:
        payload = {
            "grid": grid.name,
            "source": grid.source,
            "hash": grid.hash(),
            "control_mode": grid.control_mode,
            "sim_backend": grid.sim_backend,
            "agents": agents,
            "envs": envs,
            "cells": {
                cell_key(a, e): {
                    "agent": a,
                    "env": e,
                    "control_mode": grid.control_mode,
                    **results.get(cell_key(a, e), {}),
                }
                for a, e in selected
            },
        }
        if check:
            payload["check"] = {
                "cells": len(selected),
                "passed": len(selected) - n_fail,
                "failed": n_fail,
                "steps": steps,
            }
        print(json.dumps(payload, indent=2))
        return 1 if n_fail else 0

    def part(idx: int, item: str, which: str) -> str:
        for key, r in results.items():
            if key.split(":")[idx] == item and r.get("layout"):
                return _layout_str(r["layout"][which])
        return "?"

    t = Table(title=f"Agents ({grid.name}, {grid.source})")
    for col in ("id", "robot uid", "domain", "description", "narrowed joints (range kept)"):
        t.add_column(col)
    if results:
        t.add_column("agent part of the obs")
    for r in agents:
        row = [r["id"], r["robot_uid"], r["domain"], r["description"], _fmt_limits(r)]
        t.add_row(*row, *([part(0, r["id"], "agent")] if results else []))
    console.print(t)
    t = Table(title="Environments")
    for col in ("id", "env id", "domain", "steps", "kwargs", "description"):
        t.add_column(col)
    if results:
        t.add_column("env part of the obs")
    for r in envs:
        kw = "\n".join(f"{k}={v}" for k, v in r["kwargs"].items()) or "-"
        row = [r["id"], r["env_id"], r["domain"], str(r["max_episode_steps"]), kw, r["description"]]
        t.add_row(*row, *([part(1, r["id"], "env")] if results else []))
    console.print(t)
    if results:
        t = Table(title=f"Cells (control mode {grid.control_mode}, obs_mode state_dict)")
        cols = ["cell", "robot uid", "env id", "agent obs", "env obs", "action"]
        if check:
            cols += ["check", "time (s)"]
        for col in cols:
            t.add_column(col)
        for a, e in selected:
            key = cell_key(a, e)
            r = results[key]
            row = [key, grid.agents[a].robot_uid, grid.envs[e].env_id]
            row += [str(r.get(k, "?")) for k in ("agent_obs", "env_obs", "action")]
            if check:
                row += ["[green]pass[/]" if r.get("ok") else f"[red]FAIL[/] {r.get('error')}", f"{r['seconds']:.2f}"]
            t.add_row(*row)
        console.print(t)
    if not check:
        for key, msg in inconsistent.items():
            console.print(f"[red]{key}: {msg}[/]")
    if check:
        colour = "red" if n_fail else "green"
        console.print(f"[{colour}]{len(selected) - n_fail}/{len(selected)} cells passed[/] ({steps} steps each)")
    return 1 if n_fail else 0


# ---------------------------------------------------------------------------------------- docs/grid.md
DOC_BEGIN = "<!-- generated by `python -m modp_bench.grid.show docs/grid.md`: begin -->"
DOC_END = "<!-- generated: end -->"


def markdown_tables(payload: dict[str, Any]) -> str:
    """Markdown tables (agents, envs with their obs parts, per-cell dims and check) from ``grid --check --json``."""
    agents, envs, cells = payload["agents"], payload["envs"], payload["cells"]

    def part(idx: int, item: str, which: str) -> str:
        for key, c in cells.items():
            if key.split(":")[idx] == item and c.get("layout"):
                return " + ".join(f"`{k}`({n})" for k, n in c["layout"][which])
        return "?"

    lines = ["| agent | robot uid | description | narrowed joints [low, high] rad (range kept) | agent part |"]
    lines.append("|---|---|---|---|---|")
    for a in agents:
        lim = "<br>".join(
            f"`{j}` [{lo:g}, {hi:g}] ({a['range_kept'].get(j, float('nan')):.0%})"
            for j, (lo, hi) in a["joint_limits"].items()
        ) or ("stock" if a["base_uid"] else "-")
        lines.append(f"| {a['id']} | `{a['robot_uid']}` | {a['description']} | {lim} | {part(0, a['id'], 'agent')} |")
    lines += ["", "| env | env id | kwargs | steps | description | env part |", "|---|---|---|---|---|---|"]
    for e in envs:
        kw = ", ".join(f"`{k}={v}`" for k, v in e["kwargs"].items()) or "-"
        row = f"| {e['id']} | `{e['env_id']}` | {kw} | {e['max_episode_steps']} | {e['description']} |"
        lines.append(f"{row} {part(1, e['id'], 'env')} |")
    env_ids = [e["id"] for e in envs]
    lines += ["", "Per cell: agent obs / env obs / action dims, and the `--check` result (build + reset + steps):", ""]
    lines.append("| | " + " | ".join(env_ids) + " |")
    lines.append("|---|" + "---|" * len(env_ids))
    for a in agents:
        row = []
        for e in env_ids:
            c = cells.get(f"{a['id']}:{e}", {})
            ok = "pass" if c.get("ok") else "**FAIL**" if "ok" in c else ""
            dims = " / ".join(str(c.get(k, "?")) for k in ("agent_obs", "env_obs", "action"))
            row.append(f"{dims} {ok} {c.get('seconds', '')}s")
        lines.append(f"| {a['id']} | " + " | ".join(row) + " |")
    chk = payload.get("check", {})
    lines += [
        "",
        f'Control mode `{payload["control_mode"]}` in every cell, `obs_mode="state_dict"`, sim backend '
        f"`{payload['sim_backend']}`; grid hash `{payload['hash']}`. `--check`: {chk.get('passed')}/{chk.get('cells')} "
        f"cells passed, {chk.get('steps')} random-action steps each (times include building the scene).",
    ]
    return "\n".join(lines)


def update_doc(path: str | Path, steps: int = 5) -> None:
    """Rewrite the generated block of ``path`` from a fresh ``modp-bench grid --check --json`` run."""
    import contextlib
    import io

    from ..provenance import collect, doc_footer

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = show_grid(None, check=True, as_json=True, steps=steps)
    payload = json.loads(buf.getvalue())
    prov = collect(f"modp-bench grid --check --json --steps {steps}  (via python -m modp_bench.grid.show {path})")
    block = f"{DOC_BEGIN}\n{markdown_tables(payload)}\n{doc_footer(prov, str(path))}{DOC_END}"
    path = Path(path)
    text = path.read_text()
    if DOC_BEGIN not in text or DOC_END not in text:
        raise SystemExit(f"{path}: no generated block ({DOC_BEGIN} ... {DOC_END})")
    head, rest = text.split(DOC_BEGIN, 1)
    path.write_text(head + block + rest.split(DOC_END, 1)[1])
    if code:
        raise SystemExit(f"{path}: written, but some cells failed the check")


if __name__ == "__main__":  # pragma: no cover - maintenance entry point
    import sys

    update_doc(sys.argv[1] if len(sys.argv) > 1 else "docs/grid.md")
