"""``modp-bench report --suite metaworld``: the paper's Table 1 from finished MetaWorld runs, with Fig. 3's loss
curves.

Reads ``<runs>/<mode>/<method>/seed<k>/`` with :func:`modp_bench.report.runs.discover_runs` (``metrics.json`` with
``"suite": "metaworld"``, keyed by task, validated as the grid's; unfinished runs are skipped) and each run's
``train_log.csv``, and writes ``<out>/leaderboard.md``, ``.csv``, ``.json``, ``table1_success.png`` and
``loss_curves.png`` with :mod:`modp_bench.report.render` (provenance in every file, all written at the end). Rows
are tasks (paper name and the v3 name we ran), columns are method × mode (HPT/MoDP × finetune/scratch, as Table 1),
each "ours" column beside the paper's figure for the same column.

A task's rate pools the episodes of every seed (``k`` successes of ``n`` episodes) with the 95% Wilson interval
(:func:`modp_bench.stats.pooled_rate`). The Average row is the mean over tasks of those rates: with two or more
seeds its interval is the seed bootstrap of :func:`modp_bench.stats.seed_bootstrap_mean`; with one seed it is the
Wilson interval of all episodes together (equal episodes per task make that mean the overall proportion).
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import BenchError
from ..report.render import (
    MISSING,
    Table,
    csv_text,
    figure_png,
    format_estimate,
    json_text,
    new_figure,
    table_markdown,
    table_rich,
    write_files,
)
from ..report.runs import RunRecord, discover_runs
from ..run_folder import CONFIG
from ..stats import Estimate, pooled_rate, seed_bootstrap_mean, wilson_interval
from .tasks import MT21, PAPER_AVERAGE, PAPER_COLUMNS, V3_TO_PAPER, paper_value

DEFAULT_RUNS = Path("results/metaworld/runs")  # under the current folder (docs/architecture.md)
DEFAULT_OUT = Path("results/metaworld")
MODES = ("finetune", "scratch")
METHOD_LABEL = {"hpt": "HPT", "modp": "MoDP", "mlp": "MLP", "hpt-equal-steps": "HPT at MoDP's total steps"}
# Fig. 3's colours: MoDP red, HPT green.
METHOD_COLOR = {"hpt": "tab:green", "modp": "tab:red"}
ONE_SEED = "wilson 95% over all episodes (one seed)"


# ---- runs and their numbers ----------------------------------------------------------------------------------


def find_runs(runs: Path) -> list[RunRecord]:
    """Complete MetaWorld runs under ``runs``; a metrics.json that is not JSON (or not UTF-8) is an error."""
    runs = Path(runs)
    if not runs.is_dir():
        raise BenchError(
            "no MetaWorld runs folder: run `modp-bench run --suite metaworld --method hpt` first", runs, "--runs"
        )
    records = discover_runs(runs, "metaworld")
    for r in records:
        if r.unreadable:
            raise BenchError(r.reason, r.metrics_path)
    found = [r for r in records if r.complete]
    if not found:
        raise BenchError(
            "no complete MetaWorld runs (metrics.json with complete: true) under this folder", runs, "--runs"
        )
    return found


def _config(run_dir: Path) -> dict[str, Any]:
    """A run's config.yaml ({} without one; a damaged one is a one-line error)."""
    from ..grid.config import load_yaml

    path = Path(run_dir) / CONFIG
    cfg = load_yaml(path) if path.is_file() else {}
    if not isinstance(cfg, dict):
        raise BenchError("expected a mapping", path)
    return cfg


def _step_offset(run: RunRecord, runs: list[RunRecord]) -> int:
    """Steps a run's policy was trained before its own log starts: a method with a ``base_method`` (MoDP on its
    HPT π_base) continues from that run of the same mode and seed (the x axis of Fig. 3 and "total steps" count
    every optimiser step the weights have seen)."""
    base = _config(run.path).get("base_method")
    for r in runs if base else ():
        if (r.method, r.mode, r.seed) == (base, run.mode, run.seed):
            return int(r.metrics.get("train_steps") or 0)
    return 0


def _column_order(cols: set[tuple[str, str]]) -> list[tuple[str, str]]:
    return [c for c in PAPER_COLUMNS if c in cols] + sorted(c for c in cols if c not in PAPER_COLUMNS)


def build_table(runs: list[RunRecord]) -> dict:
    """Per (method, mode) column: per-task pooled rates with intervals, the average, and the paper's figures.
    Every Table-1 column appears (ours "not run" where no run exists), plus any other method found."""
    for r in runs:
        if outside := sorted(set(r.cells) - set(MT21)):
            raise BenchError(f"tasks outside Table 1: {', '.join(outside)}", r.metrics_path, "cells")
    tasks = [t for t in MT21 if any(t in r.cells for r in runs)]
    by_col: dict[tuple[str, str], list[RunRecord]] = {}
    for r in runs:
        by_col.setdefault((r.method, r.mode), []).append(r)
    columns = []
    for method, mode in _column_order(set(by_col) | set(PAPER_COLUMNS)):
        col_runs = sorted(by_col.get((method, mode), []), key=lambda r: r.seed)
        cells = {}
        for t in tasks:
            have = [r.cells[t] for r in col_runs if t in r.cells]
            if have:
                k, n = sum(c["successes_once"] for c in have), sum(c["episodes"] for c in have)
                pooled = {"seeds": len(have), **_rate(pooled_rate(k, n)), "paper": paper_value(t, method, mode)}
                cells[t] = {"successes": k, "episodes": n, **pooled}
        columns.append(
            {
                "method": method,
                "mode": mode,
                "seeds": [r.seed for r in col_runs],
                "runs": [_run_summary(r, runs) for r in col_runs],
                "cells": cells,
                "average": _average(cells, col_runs, method, mode, tasks),
            }
        )
    return {"tasks": tasks, "columns": columns}


def _rate(est: Estimate | None) -> dict[str, float | None]:
    return {"rate": est.value, "low": est.low, "high": est.high} if est else dict.fromkeys(("rate", "low", "high"))


def _average(cells: dict, runs: list[RunRecord], method: str, mode: str, tasks: list[str]) -> dict | None:
    if not cells:  # not run: the paper's average only
        paper, note = _paper_average(tasks, method, mode)
        return None if paper is None else {**_rate(None), "interval": "not run", "tasks": 0, "paper": paper,
                                           "paper_note": note}  # fmt: skip
    covered = list(cells)
    full = [r for r in runs if all(t in r.cells for t in covered)]
    if len(full) >= 2:
        s = np.array([[r.cells[t]["successes_once"] for t in covered] for r in full])
        e = np.array([[r.cells[t]["episodes"] for t in covered] for r in full])
        est = seed_bootstrap_mean(s, e)
    else:
        k, n = sum(c["successes"] for c in cells.values()), sum(c["episodes"] for c in cells.values())
        est = Estimate(sum(c["rate"] for c in cells.values()) / len(cells), *wilson_interval(k, n), ONE_SEED)
    paper, note = _paper_average(covered, method, mode)
    return {**_rate(est), "interval": est.method, "tasks": len(covered), "paper": paper, "paper_note": note}


def _paper_average(tasks: list[str], method: str, mode: str) -> tuple[float | None, str]:
    rows = [paper_value(t, method, mode) for t in tasks]
    if not rows or any(p is None for p in rows):
        return None, "no paper column"
    if len(tasks) == len(MT21):
        return PAPER_AVERAGE[PAPER_COLUMNS.index((method, mode))], "as printed in Table 1"
    return sum(rows) / len(rows), f"mean of Table 1 over these {len(tasks)}"


def _run_summary(r: RunRecord, runs: list[RunRecord]) -> dict:
    m, before = r.metrics, _step_offset(r, runs)
    prov = m.get("provenance", {})
    return {
        "dir": _rel(r.path),
        "method": r.method,
        "mode": r.mode,
        "seed": r.seed,
        "profile": m.get("profile"),
        "train_steps": m.get("train_steps"),
        "base_steps": before,
        "total_steps": int(m.get("train_steps") or 0) + before,
        "demos_per_task": m.get("demos_per_task"),
        "timing": m.get("timing", {}),
        "command": prov.get("command"),
        "commit": prov.get("commit"),
        "avg_success_once": m.get("avg_success_once"),
    }


def _rel(path: str | Path) -> str:
    p = Path(path).resolve()
    try:
        return str(p.relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(p)


# ---- tables, Markdown, CSV -----------------------------------------------------------------------------------

INTRO = """# MetaWorld MT21: the paper's Table 1, reproduced

Success rate = fraction of evaluation episodes with `info['success']` at any step (an episode ends at its
first success or at 500 steps), pooled over seeds, with the 95% Wilson interval in brackets.
Each **ours** column is our run; the **paper** column beside it is the paper's Table 1 for the same method
and training mode (transcribed, not re-measured). The paper ran MetaWorld v2 tasks; MetaWorld 3.1.1 has
only v3 (docs/metaworld.md).
"""
STEPS_NOTE = (
    "*own steps*: the run's optimiser steps; *total steps*: including those of the HPT π_base a MoDP run starts "
    "from (MoDP is built on a trained HPT policy, docs/metaworld.md), i.e. every step its weights have seen. "
    "*commit*: the checkout when the run wrote metrics.json (`-dirty`: with uncommitted changes in tracked files)."
)
FIGURES_NOTE = (
    "Figures: `table1_success.png` (ours vs paper per task); `loss_curves.png` (like the paper's Fig. 3: each "
    "method's imitation loss on training batches and on the held-out validation episodes per logged step; "
    "MoDP's curve continues after the steps of its HPT π_base)."
)


def _label(method: str, mode: str) -> str:
    return f"{METHOD_LABEL.get(method, method)} {mode}"


def _column(c: dict, ours: str = "") -> str:
    return f"{_label(c['method'], c['mode'])}{ours}" + ("" if c["runs"] else " (not run)")


def _ours(x: dict | None) -> str:
    return MISSING if x is None or x["rate"] is None else format_estimate(Estimate(x["rate"], x["low"], x["high"], ""))


def _paper(value: float | None) -> str:
    return MISSING if value is None else f"{value:.2f}"


def table1(table: dict) -> Table:
    """Table 1: a row per task and the Average row; ours and the paper's figure per column; notes on averages,
    unequal training and columns not run."""
    cols = table["columns"]
    head = ["Task (paper → MetaWorld 3.1.1)"]
    for c in cols:
        head += [_column(c, " — ours"), "paper"]
    rows = []
    for t in table["tasks"]:
        row = [f"{V3_TO_PAPER[t]} → {t}"]
        for c in cols:
            row += [_ours(c["cells"].get(t)), _paper(paper_value(t, c["method"], c["mode"]))]
        rows.append(row)
    avg = ["**Average**"]
    for c in cols:
        a = c["average"]
        avg += [f"**{_ours(a)}**" if a and a["rate"] is not None else MISSING, _paper(a["paper"] if a else None)]
    return Table("MetaWorld MT21: the paper's Table 1", head, [*rows, avg], _table1_notes(cols, table["tasks"]))


def _table1_notes(cols: list[dict], tasks: list[str]) -> list[str]:
    notes = [
        f"{_label(c['method'], c['mode'])}: {a['tasks']} tasks, interval: {a['interval']}; paper: {a['paper_note']}."
        for c in cols
        if (a := c["average"]) and a["rate"] is not None
    ]
    steps = {(c["method"], c["mode"]): {r["total_steps"] for r in c["runs"]} for c in cols if c["runs"]}
    on_base = {(c["method"], c["mode"]) for c in cols if any(r["total_steps"] > r["train_steps"] for r in c["runs"])}
    for (method, mode), total in steps.items():
        hpt = steps.get(("hpt", mode))
        if (method, mode) not in on_base or not hpt or total == hpt:
            continue
        peers = [_label(m, md) for (m, md), t in steps.items() if md == mode and t == total and m != method]
        advice = (
            f"{', '.join(peers)} saw as many steps in all: compare with {'it' if len(peers) == 1 else 'them'}"
            if peers
            else "the equal-compute control is `modp-bench run --suite metaworld --method hpt-equal-steps`"
        )
        notes.append(
            f"**Unequal training:** {_label(method, mode)} weights saw {'/'.join(map(str, sorted(total)))} "
            f"optimiser steps (its own plus its base run's), HPT {mode} {'/'.join(map(str, sorted(hpt)))}; "
            f"{advice} (docs/metaworld.md)."
        )
    not_run = [_label(c["method"], c["mode"]) for c in cols if not c["runs"]]
    if not_run:
        notes.append(
            f"Not run: {', '.join(not_run)} (only the paper's figures are shown). The finetune columns need a "
            "pretrained HPT trunk file: `modp-bench run --suite metaworld --method hpt|modp --init PATH "
            "--freeze-trunk`."
        )
    if len(tasks) == len(MT21):
        means = [sum(paper_value(t, m, md) for t in MT21) / len(MT21) for m, md in PAPER_COLUMNS]
        notes.append(
            "The paper's printed averages (0.53 / 0.79 / 0.68 / 0.84) are shown as printed; the means of its rows "
            "are " + " / ".join(f"{x:.3f}" for x in means) + "."
        )
    return notes


def runs_table(table: dict) -> Table:
    def num(x: Any) -> str:
        return MISSING if x is None else f"{float(x):.0f}"

    cols = ["column", "seed", "profile", "own steps", "total steps", "demos/task", "train s", "eval s", "command"]
    rows = []
    for c in table["columns"]:
        for r in c["runs"]:
            counts = (r["seed"], r["profile"], r["train_steps"], r["total_steps"], r["demos_per_task"])
            tm = r["timing"] or {}
            rows.append([_label(c["method"], c["mode"]), *map(str, counts), num(tm.get("train_s")),
                         num(tm.get("eval_s")), f"`{r['command']}` (commit `{r['commit']}`)"])  # fmt: skip
    return Table("Runs", cols, rows, [STEPS_NOTE], align="lrlrrrrrl")


def summary_table(table: dict) -> Table:
    """For the terminal: each column's Average, ours beside the paper's, with Table 1's notes."""
    rows = []
    for c in table["columns"]:
        a = c["average"]
        seeds = f"{len(c['seeds'])} ({','.join(map(str, c['seeds']))})" if c["seeds"] else "0"
        rows.append([_column(c), seeds, str(a["tasks"] if a else 0), _ours(a), _paper(a["paper"] if a else None)])
    notes = [*_table1_notes(table["columns"], table["tasks"]), "Per task: leaderboard.md (Table 1)."]
    title = "MetaWorld MT21: the average of the paper's Table 1 (success rate, 95% intervals)"
    return Table(title, ["column", "seeds", "tasks", "ours", "paper"], rows, notes)


def markdown_text(table: dict, prov: dict) -> str:
    """The heading and text, Table 1 with its notes, the runs, and the provenance footer."""
    from ..provenance import markdown_footer

    t1, runs = table1(table), runs_table(table)
    notes = "".join(f"- {n}\n" for n in t1.notes)
    parts = [
        INTRO,
        table_markdown(replace(t1, title="", notes=[])),
        f"Average row: ours is the mean over the tasks of that column;\n{notes}",
        "## Runs\n",
        table_markdown(replace(runs, title="", notes=[])),
        *(f"{n}\n" for n in (*runs.notes, FIGURES_NOTE)),
    ]
    return "\n".join(parts) + markdown_footer(prov)


CSV_FIELDS = ("task", "paper_task", "method", "mode", "seeds", "episodes", "successes", "success_once", "ci_low",
              "ci_high", "paper")  # fmt: skip


def csv_rows(table: dict) -> list[dict[str, Any]]:
    """A row per task and column (a column not run: the paper's figure only), then the column's average."""

    def row(task: str, paper_task: str, c: dict, x: dict, seeds: int | None) -> dict[str, Any]:
        f4 = [None if x.get(k) is None else f"{x[k]:.4f}" for k in ("rate", "low", "high", "paper")]
        counts = (seeds, x.get("episodes"), x.get("successes"))
        return dict(zip(CSV_FIELDS, (task, paper_task, c["method"], c["mode"], *counts, *f4), strict=True))

    rows = []
    for c in table["columns"]:
        for t in table["tasks"]:
            x = c["cells"].get(t) or {"paper": paper_value(t, c["method"], c["mode"])}
            rows.append(row(t, V3_TO_PAPER[t], c, x, x.get("seeds", 0)))
        if c["average"]:
            rows.append(row("average", "Average", c, c["average"], len(c["seeds"]) or None))
    return rows


# ---- figures -------------------------------------------------------------------------------------------------


def _read_csv(path: Path, columns: tuple[str, ...]):
    import pandas as pd

    try:
        df = pd.read_csv(path)
    except (OSError, ValueError) as exc:  # pandas' parser errors and UnicodeDecodeError are ValueErrors
        raise BenchError(f"unreadable CSV ({exc.__class__.__name__}: {exc})", path) from None
    if any(c not in df.columns for c in columns):
        raise BenchError(f"needs columns {' and '.join(columns)}", path, "columns")
    return df


def load_loss_curves(run_dir: Path):
    """A run's imitation-loss curves: DataFrame ``step``, ``train`` (every logged step) and ``val`` (validation
    steps, NaN elsewhere), or None without a train_log.csv.

    ``train`` is train_log.csv's ``action_loss`` (HPT: equal to ``loss``). ``val`` comes from
    ``val_action_loss.csv`` (the imitation loss on the held-out episodes); for an HPT run without that file it is
    ``val_loss``, which for HPT is the same quantity. MoDP's ``val_loss`` includes λ·L_AEPD and is not used.
    """
    import pandas as pd

    run_dir = Path(run_dir)
    if not (run_dir / "train_log.csv").exists():
        return None
    df = _read_csv(run_dir / "train_log.csv", ("step", "loss"))
    out = pd.DataFrame({"step": df["step"], "train": df["action_loss"] if "action_loss" in df else df["loss"]})
    out["val"] = float("nan")
    val_path = run_dir / "val_action_loss.csv"
    if val_path.exists():
        v = _read_csv(val_path, ("step", "val_action_loss")).drop_duplicates("step", keep="last")
        out["val"] = out["step"].map(v.set_index("step")["val_action_loss"])
    elif "val_loss" in df and _objective_is_imitation(_config(run_dir).get("policy")):
        out["val"] = pd.to_numeric(df["val_loss"], errors="coerce")
    return out


def _objective_is_imitation(policy: object) -> bool:
    """Whether a policy's training loss is the imitation loss alone (no sections of its own adding terms, as
    MoDP's λ·L_AEPD), so that its logged ``val_loss`` is comparable to another's validation imitation loss."""
    from ..policies import get_policy_spec

    try:
        spec = get_policy_spec(str(policy))
    except BenchError:
        return False
    return spec.trains and not spec.sections and spec.from_base is None


def loss_curves_png(runs: list[RunRecord], prov: dict) -> bytes | None:
    """Training (dashed) and validation (solid) imitation loss per logged step for each method, one panel per
    mode, with an inset on the later half of training (as Fig. 3); see :func:`load_loss_curves`. None when no
    run has a log."""
    curves = []
    for r in sorted(runs, key=lambda r: (r.mode, r.method, r.seed)):
        df = load_loss_curves(r.path)
        if df is not None and len(df):
            df = df.copy()
            df["step"] = df["step"] + _step_offset(r, runs)
            curves.append((r, df))
    if not curves:
        return None
    found = {r.mode for r, _ in curves}
    modes = [m for m in MODES if m in found] + sorted(found - set(MODES))
    fig = new_figure((7.0 * len(modes), 4.4))
    for ax, mode in zip(fig.subplots(1, len(modes), squeeze=False)[0], modes, strict=True):
        inset = ax.inset_axes([0.5, 0.45, 0.46, 0.42])
        here = [(r, df) for r, df in curves if r.mode == mode]
        last = max(float(df["step"].max()) for _, df in here)
        first = min(float(df["step"].min()) for _, df in here)
        cut = first + (last - first) / 2
        for r, df in here:
            color = METHOD_COLOR.get(r.method)
            name = f"{METHOD_LABEL.get(r.method, r.method)} s{r.seed}"
            late = df[df["step"] >= cut]
            ax.plot(df["step"], df["train"], ls="--", color=color, alpha=0.7, label=f"{name} train")
            inset.plot(late["step"], late["train"], ls="--", color=color, alpha=0.7)
            if df["val"].notna().any():
                v = df.dropna(subset=["val"])
                lv = v[v["step"] >= cut]
                ax.plot(v["step"], v["val"], ls="-", marker=".", color=color, label=f"{name} val")
                inset.plot(lv["step"], lv["val"], ls="-", marker=".", color=color)
        ax.set_title(f"MetaWorld, {mode}: training (dashed) and validation (solid) loss")
        ax.set_xlabel("optimiser step (MoDP continues from its HPT π_base)")
        ax.set_ylabel("imitation loss (smooth-L1, normalised actions)")
        ax.set_yscale("log")
        inset.set_yscale("log")
        inset.tick_params(labelsize=7)
        inset.set_title("later half", fontsize=8)
        ax.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    return figure_png(fig, "MetaWorld: training and validation imitation loss", prov, dpi=120)


def success_png(table: dict, prov: dict) -> bytes:
    """Per-task success of the columns that were run (ours with Wilson interval, the paper's as black ticks)."""
    tasks, cols = table["tasks"], [c for c in table["columns"] if c["runs"]]
    x = np.arange(len(tasks))
    width = 0.8 / max(len(cols), 1)
    fig = new_figure((max(6.0, 0.6 * len(tasks) + 2), 4.5))
    ax = fig.subplots()
    for j, c in enumerate(cols):
        xs = x - 0.4 + width * (j + 0.5)
        rate, low, high = ([c["cells"].get(t, {}).get(k, math.nan) for t in tasks] for k in ("rate", "low", "high"))
        rate, low, high = np.array(rate), np.array(low), np.array(high)
        paper = np.array([paper_value(t, c["method"], c["mode"]) for t in tasks], dtype=float)  # None -> nan
        alpha = 1.0 if c["mode"] == "scratch" else 0.55
        label = f"{_label(c['method'], c['mode'])} (ours)"
        ax.bar(xs, rate, width, color=METHOD_COLOR.get(c["method"]), alpha=alpha, label=label)
        ax.errorbar(xs, rate, yerr=[rate - low, high - rate], fmt="none", ecolor="black", lw=0.8, capsize=2)
        ax.scatter(xs, paper, marker="_", s=120, color="black", zorder=3)
    ax.scatter([], [], marker="_", s=120, color="black", label="paper (Table 1)")
    ax.set_xticks(x)
    ax.set_xticklabels([t.removesuffix("-v3") for t in tasks], rotation=60, ha="right", fontsize=8)
    ax.set_ylim(0, 1.22)  # room for the legend above the bars
    ax.set_yticks([0, 0.2, 0.4, 0.6, 0.8, 1.0])
    ax.set_ylabel("success rate (any step)")
    title = "MetaWorld MT21: ours (bars, 95% Wilson) vs the paper's Table 1 (black ticks)"
    ax.set_title(title)
    ax.legend(fontsize=7, ncol=len(cols) + 1, loc="upper center")
    fig.tight_layout()
    return figure_png(fig, title, prov, dpi=120)


# ---- the command ---------------------------------------------------------------------------------------------


def report_metaworld(runs: Path | None, out: Path | None, console: Any = None) -> dict:
    """Write leaderboard.md/.csv/.json, table1_success.png and loss_curves.png and print the averages;
    returns the table (the JSON's ``tasks`` and ``columns``)."""
    from rich.console import Console

    from ..provenance import collect

    out_dir = Path(out) if out is not None else DEFAULT_OUT
    found = find_runs(Path(runs) if runs is not None else DEFAULT_RUNS)
    table = build_table(found)
    prov = collect()
    curves = loss_curves_png(found, prov)
    figures = {"table1_success.png": success_png(table, prov), **({"loss_curves.png": curves} if curves else {})}
    payload = {
        "suite": "metaworld",
        "metric": "success_once",
        "tasks": table["tasks"],
        "paper_names": {t: V3_TO_PAPER[t] for t in table["tasks"]},
        "columns": table["columns"],
        "figures": list(figures),
    }
    files: dict[Path, str | bytes] = {
        out_dir / "leaderboard.md": markdown_text(table, prov),
        out_dir / "leaderboard.csv": csv_text(CSV_FIELDS, csv_rows(table), prov),
        out_dir / "leaderboard.json": json_text(payload, prov),
        **{out_dir / name: png for name, png in figures.items()},
    }
    write_files(files)
    console = console or Console()
    console.print(table_rich(summary_table(table)))
    console.print(f"wrote {', '.join(str(p) for p in files)}", markup=False)
    return table
