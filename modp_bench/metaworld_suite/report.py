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

Beside Table 1 (docs/metaworld.md, "The report"): the paired differences MoDP − hpt-equal-steps and MoDP − HPT per
mode (the mean over the seeds both ran of the difference of their 21-task averages, seed bootstrap over those
seeds); the Table-3 block (MoDP and its three ablations, in the finetune mode when all four ran there); Fig. 6
(success against K and against γ, read from each run's config.yaml, seed 0), ``fig6_prototypes.png``,
``fig6_gamma.png`` and ``fig6.csv``; and MoDP's mechanism check per run. A finetune column is labelled "trunk
pretrained here" when every run's ``init`` is a modp-bench checkpoint (never HPT-Base, the paper's trunk).
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import BenchError
from ..report.paper import ABLATIONS, TABLE3_ROWS
from ..report.render import (
    MISSING,
    Table,
    csv_text,
    figure_png,
    format_estimate,
    json_text,
    new_figure,
    nmi_text,
    routing_text,
    routing_verdict,
    table_markdown,
    table_rich,
    write_files,
)
from ..report.runs import RunRecord, discover_runs
from ..run_folder import CONFIG
from ..stats import BOOTSTRAP_RESAMPLES, Estimate, pooled_rate, run_bootstrap_mean, seed_bootstrap_mean, wilson_interval
from .tasks import MT21, PAPER_AVERAGE, PAPER_COLUMNS, V3_TO_PAPER, paper_value

DEFAULT_RUNS = Path("results/metaworld/runs")  # under the current folder (docs/architecture.md)
DEFAULT_OUT = Path("results/metaworld")
MODES = ("finetune", "scratch")
METHOD_LABEL = {
    "hpt": "HPT",
    "modp": "MoDP",
    "mlp": "MLP",
    "hpt-equal-steps": "HPT at MoDP's total steps",
    "hpt-from-short": "HPT continued from hpt-short",
    "hpt-budget": "HPT at the whole budget",
}
#: Methods whose label is followed by their name (labels that describe a control).
NAMED_CONTROLS = ("hpt-equal-steps", "hpt-from-short", "hpt-budget")
# Fig. 3's colours: MoDP red, HPT green.
METHOD_COLOR = {"hpt": "tab:green", "modp": "tab:red"}
ONE_SEED = "wilson 95% over all episodes (one seed)"
PRETRAINED_HERE = "trunk pretrained here"
PAPER_TRUNK = "HPT-Base trunk"  # the paper's finetune columns start from HPT's own pretrained trunk
#: The paired differences beside Table 1: (method, baseline).
PAIRED = (("modp", "hpt-equal-steps"), ("modp", "hpt"))
#: Those of the from-scratch reading (one budget, a short pi_base), listed when modp-from-short has runs.
FROM_SHORT_PAIRED = (("modp-from-short", "hpt-from-short"), ("modp-from-short", "hpt-budget"))
ONE_PAIR = "one seed: no interval"
PAIRED_INTERVAL = f"seed bootstrap 95% ({BOOTSTRAP_RESAMPLES} resamples of the paired seeds)"
#: Fig. 6's panels: panel -> the modp.* key on its x axis, its file, its axis label.
FIG6_PANELS = {
    "prototypes": ("num_prototypes", "fig6_prototypes.png", "number of prototypes K (K_α = K_ε)", "K"),
    "gamma": ("gamma", "fig6_gamma.png", "mask threshold γ (Eq. 9)", "γ"),
}
FIG6_FIELDS = ("panel", "method", "mode", "seed", "num_prototypes", "gamma", "success", "low", "high", "episodes")
FIG6_SEED = 0
#: The paper's defaults, marked in Fig. 6 (Sec. 5.3: "We adopt 6 prototypes", "We adopt gamma = 0.05").
PAPER_FIG6_DEFAULTS = {"num_prototypes": 6, "gamma": 0.05}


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


def _mode_order(modes: set[str]) -> list[str]:
    return [m for m in MODES if m in modes] + sorted(modes - set(MODES))


def _run_average(r: RunRecord, tasks: list[str] | None = None) -> float:
    """A run's average success over ``tasks`` (default: every task it evaluated), the mean of per-task rates."""
    tasks = [t for t in MT21 if t in r.cells] if tasks is None else tasks
    return float(np.mean([r.cells[t]["successes_once"] / r.cells[t]["episodes"] for t in tasks]))


# ---- where a finetune run's trunk came from (Table 1's finetune columns) --------------------------------------


def trunk_origin(cfg: dict[str, Any], cache: dict[str, tuple[bool, str]] | None = None) -> dict[str, Any]:
    """A run's trunk from its config.yaml: ``init`` (the file or None), ``freeze_trunk``, and ``here``: whether the
    file is a modp-bench checkpoint (``CHECKPOINT_FORMAT``), i.e. a trunk pretrained by this project and not HPT-Base.
    A file that is gone is judged by its name (``checkpoint.pt``: a modp-bench run's checkpoint); ``evidence`` says
    which, and the digest of the weights the run loaded (``init_digest``), so runs of one file that started from two
    trunks are told apart. ``cache`` maps a path already read to its answer (one load per trunk file per report)."""
    from ..checkpoint import CHECKPOINT, CHECKPOINT_FORMAT, load_checkpoint

    init, frozen = cfg.get("init"), bool(cfg.get("freeze_trunk"))
    if not init:
        return {"init": None, "freeze_trunk": frozen, "here": False, "evidence": "no init (random trunk)"}
    path = Path(str(init))
    key = str(path.resolve()) if path.exists() else str(path)
    if cache is not None and key in cache:
        here, evidence = cache[key]
    elif path.is_file():
        try:
            here = load_checkpoint(path).get("format") == CHECKPOINT_FORMAT
            evidence = "a modp-bench checkpoint" if here else "not a modp-bench checkpoint"
        except BenchError as exc:
            here, evidence = False, f"not a modp-bench checkpoint ({exc.message})"
    else:
        here = path.name == CHECKPOINT
        evidence = f"file not found; {'named' if here else 'not named'} {CHECKPOINT}"
    if cache is not None:
        cache[key] = (here, evidence)
    if cfg.get("init_digest"):  # the trunk's weights as the run loaded them (runs older than the key lack it)
        evidence += f", weights `{cfg['init_digest']}`"
    return {"init": str(init), "freeze_trunk": frozen, "here": here, "evidence": evidence}


def _column_label(method: str, mode: str, runs: list[dict]) -> str:
    """``HPT finetune (trunk pretrained here)`` when every run of a finetune column starts from a modp-bench
    checkpoint, else ``HPT finetune`` (see :func:`trunk_origin`)."""
    base = _label(method, mode)
    if mode == "finetune" and runs and all(r["trunk"]["here"] for r in runs):
        return f"{base} ({PRETRAINED_HERE})"
    return base


# ---- Table 1 -------------------------------------------------------------------------------------------------


def build_table(runs: list[RunRecord]) -> dict:
    """Per (method, mode) column: per-task pooled rates with intervals, the average, the paper's figures, the
    column's label (:func:`_column_label`) and whether Table 1 shows it (the ablations of Table 3 and the variants
    of Fig. 6 have their own blocks). Every Table-1 column appears (ours "not run" where no run exists), plus any
    other method found."""
    for r in runs:
        if outside := sorted(set(r.cells) - set(MT21)):
            raise BenchError(f"tasks outside Table 1: {', '.join(outside)}", r.metrics_path, "cells")
    tasks = [t for t in MT21 if any(t in r.cells for r in runs)]
    by_col: dict[tuple[str, str], list[RunRecord]] = {}
    for r in runs:
        by_col.setdefault((r.method, r.mode), []).append(r)
    cfgs = {r.path: _config(r.path) for r in runs}
    defaults = modp_defaults()
    apart = set(ABLATIONS) | {r.method for r in runs if r.method != "modp" and fig6_panels(cfgs[r.path], defaults)}
    cache: dict[str, tuple[bool, str]] = {}
    columns = []
    for method, mode in _column_order(set(by_col) | set(PAPER_COLUMNS)):
        col_runs = sorted(by_col.get((method, mode), []), key=lambda r: r.seed)
        cells = {}
        for t in tasks:
            have = [r for r in col_runs if t in r.cells]
            if have:
                k = sum(r.cells[t]["successes_once"] for r in have)
                n = sum(r.cells[t]["episodes"] for r in have)
                pooled = {"seeds": len(have), **_rate(pooled_rate(k, n)), "paper": paper_value(t, method, mode)}
                cells[t] = {"successes": k, "episodes": n, **pooled, "seed_list": [r.seed for r in have]}
        summaries = [_run_summary(r, runs, cfgs[r.path], cache) for r in col_runs]
        columns.append(
            {
                "method": method,
                "mode": mode,
                "label": _column_label(method, mode, summaries),
                "in_table1": method not in apart,
                "seeds": [r.seed for r in col_runs],
                "runs": summaries,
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


def _run_summary(r: RunRecord, runs: list[RunRecord], cfg: dict[str, Any], cache: dict) -> dict:
    m, before = r.metrics, _step_offset(r, runs)
    prov = m.get("provenance", {})
    modp = cfg.get("modp") if isinstance(cfg.get("modp"), dict) else {}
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
        "policy": cfg.get("policy"),
        "trunk": trunk_origin(cfg, cache),
        **({"num_prototypes": modp.get("num_prototypes"), "gamma": modp.get("gamma")} if modp else {}),
    }


def _rel(path: str | Path) -> str:
    p = Path(path).resolve()
    try:
        return str(p.relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(p)


# ---- paired differences beside Table 1 ------------------------------------------------------------------------


def paired_differences(runs: list[RunRecord]) -> list[dict[str, Any]]:
    """Per mode and pair of :data:`PAIRED` (and :data:`FROM_SHORT_PAIRED` when modp-from-short ran): the mean
    over the seeds both methods ran of (the method's average over the tasks both runs evaluated − the baseline's),
    with a seed-bootstrap 95% interval over those paired seeds (:func:`modp_bench.stats.run_bootstrap_mean`, as
    the grid's paired differences; none with one seed)."""
    out = []
    modes = _mode_order({r.mode for r in runs} | set(MODES))
    pairs = PAIRED + (FROM_SHORT_PAIRED if any(r.method == "modp-from-short" for r in runs) else ())
    for mode in modes:
        for method, base in pairs:
            a = {r.seed: r for r in runs if (r.method, r.mode) == (method, mode)}
            b = {r.seed: r for r in runs if (r.method, r.mode) == (base, mode)}
            per_seed = []
            for seed in sorted(set(a) & set(b)):
                tasks = [t for t in MT21 if t in a[seed].cells and t in b[seed].cells]
                if tasks:
                    x, y = _run_average(a[seed], tasks), _run_average(b[seed], tasks)
                    per_seed.append(
                        {"seed": seed, "tasks": len(tasks), "method": x, "baseline": y, "difference": x - y}
                    )
            entry: dict[str, Any] = {"mode": mode, "method": method, "baseline": base,
                                     "seeds": [p["seed"] for p in per_seed], "per_seed": per_seed}  # fmt: skip
            if per_seed:
                est = run_bootstrap_mean([p["difference"] for p in per_seed])
                interval = ONE_PAIR if est.low is None else PAIRED_INTERVAL
                entry |= {"value": est.value, "low": est.low, "high": est.high, "interval": interval}
                entry |= {"method_mean": float(np.mean([p["method"] for p in per_seed]))}
                entry |= {"baseline_mean": float(np.mean([p["baseline"] for p in per_seed]))}
            else:
                missing = [_label(m, mode) for m, d in ((method, a), (base, b)) if not d]
                why = f"not run: {', '.join(missing)}" if missing else "no seed run by both"
                entry |= {"value": None, "low": None, "high": None, "interval": why}
            out.append(entry)
    return out


def _signed(value: float | None, low: float | None, high: float | None, interval: str) -> str:
    if value is None:
        return MISSING
    if low is None or high is None:
        return f"{value:+.3f} ({interval})"
    return f"{value:+.3f} [{low:+.3f}, {high:+.3f}]"


def paired_table(paired: list[dict[str, Any]]) -> Table:
    """MoDP − hpt-equal-steps and MoDP − HPT per mode over the paired seeds (the 21-task averages)."""
    rows = []
    for p in paired:
        seeds = f"{len(p['seeds'])} ({','.join(map(str, p['seeds']))})" if p["seeds"] else "0"
        means = [f"{p[k]:.3f}" if p["seeds"] else MISSING for k in ("method_mean", "baseline_mean")]
        diff = _signed(p["value"], p["low"], p["high"], p["interval"]) if p["seeds"] else p["interval"]
        rows.append([p["mode"], f"{_name(p['method'])} − {_name(p['baseline'])}", seeds, *means, diff])
    notes = [
        "Each difference: the mean over the seeds both methods ran (paired seeds) of (MoDP's average over the "
        "tasks both runs evaluated − the baseline's); 95% interval from resampling the paired seeds with "
        f"replacement ({BOOTSTRAP_RESAMPLES} resamples); with {ONE_PAIR}. MoDP, baseline: each one's average over "
        "the same paired seeds. hpt-equal-steps is HPT continued from the same π_base for MoDP's steps (as many "
        "optimiser steps in all as MoDP); HPT is that π_base itself."
    ]
    if any(p["method"] == "modp-from-short" for p in paired):
        notes.append(
            "From scratch, one budget (docs/metaworld.md): modp-from-short is MoDP trained 3500 steps on the "
            "500-step π_base hpt-short; hpt-from-short is that π_base continued with the HPT loss for the same "
            "3500 steps (its paired control), hpt-budget HPT trained the 4000 steps from scratch in one schedule."
        )
    cols = ["mode", "pair", "paired seeds", "MoDP", "baseline", "MoDP − baseline [95%]"]
    title = "Paired differences: MoDP − its controls over the seeds both ran (21-task averages)"
    return Table(title, cols, rows, notes, align="llrrrr")


def _name(method: str) -> str:
    return f"{METHOD_LABEL.get(method, method)}" + (f" (`{method}`)" if method in NAMED_CONTROLS else "")


# ---- Table 3: MoDP and its ablations ---------------------------------------------------------------------------


def table3_block(table: dict) -> dict[str, Any]:
    """The rows of :data:`modp_bench.report.paper.TABLE3_ROWS` in one mode: finetune when all four methods have
    finetune runs there (the paper's full-MoDP figure, 0.68, is its Table 1 MoDP finetune average), else scratch;
    each row the column's seeds and 21-task average (as Table 1's Average) beside the paper's figure."""
    cols = {(c["method"], c["mode"]): c for c in table["columns"]}
    names = [m for m, _, _ in TABLE3_ROWS]
    no_ft = [m for m in names if not (c := cols.get((m, "finetune"))) or not c["runs"]]
    if not no_ft:
        mode, why = "finetune", "all four methods have finetune runs"
    else:
        mode, why = "scratch", f"no finetune runs of {', '.join(no_ft)}"
    rows = []
    for method, marks, paper in TABLE3_ROWS:
        c = cols.get((method, mode))
        a = c["average"] if c and c["runs"] else None
        rows.append(
            {
                "method": method,
                "components": dict(zip(("agent_env_prototypes", "policy_prototypes", "aepd_loss"), marks, strict=True)),
                "label": c["label"] if c else _label(method, mode),
                "seeds": c["seeds"] if c else [],
                "average": None if a is None else {k: a[k] for k in ("rate", "low", "high", "interval", "tasks")},
                "paper_table3": paper,
            }
        )
    return {"mode": mode, "why": why, "rows": rows}


def table3_table(block: dict[str, Any]) -> Table:
    """Table 3's layout: the components, seeds, ours (21-task average, 95%) and the paper's Table 3 figure."""
    rows = []
    intervals: dict[str, list[str]] = {}
    for r in block["rows"]:
        a = r["average"]
        if a:
            intervals.setdefault(a["interval"], []).append(r["method"])
        seeds = f"{len(r['seeds'])} ({','.join(map(str, r['seeds']))})" if r["seeds"] else "0 (not run)"
        rows.append([r["method"], *("✓" if x else "" for x in r["components"].values()), seeds,
                     str(a["tasks"]) if a else MISSING, _ours(a), f"{r['paper_table3']:.2f}"])  # fmt: skip
    notes = [
        f"Mode: {block['mode']} ({block['why']}). Ours: the mean over the tasks of the rates pooled over the seeds, "
        "with its 95% interval as in Table 1's Average row: "
        + "; ".join(f"{how} ({', '.join(ms)})" for how, ms in intervals.items())
        + ". Paper: Table 3's Avg. as printed; its full-MoDP figure (0.68) is also its Table 1 MoDP finetune "
        "average."
    ]
    missing = [r["method"] for r in block["rows"] if not r["average"]]
    if missing:
        notes.append(
            f"Not run in {block['mode']}: {', '.join(missing)} (`STAGE=table3 bash scripts/metaworld_sweep.sh` runs "
            "the ablations, finetune by default)."
        )
    cols = ["Method", "Agent-Env Prototypes", "Policy Prototypes", "L_AEPD", "seeds", "tasks", "ours", "paper"]
    return Table(f"Table 3: MoDP's ablations — {block['mode']}", cols, rows, notes, align="lllllrrr")


# ---- Fig. 6: success against K and γ --------------------------------------------------------------------------


def modp_defaults() -> dict[str, Any]:
    """baselines/modp.yaml's own ``modp:`` section: the setting every other key of a Fig. 6 point must have."""
    from ..methods import load_method

    raw, path = load_method("modp")
    sec = raw.get("modp")
    if not isinstance(sec, dict) or not all(k in sec for k in ("num_prototypes", "gamma")):
        raise BenchError("expected a modp: section with num_prototypes and gamma", path, "modp")
    return sec


def _same(a: Any, b: Any) -> bool:
    numbers = (int, float)
    if isinstance(a, numbers) and isinstance(b, numbers) and not isinstance(a, bool) and not isinstance(b, bool):
        return math.isclose(float(a), float(b), rel_tol=1e-9, abs_tol=1e-12)
    return a == b


def _modp_differs(cfg: dict[str, Any], defaults: dict[str, Any]) -> list[str]:
    sec = cfg.get("modp") if isinstance(cfg.get("modp"), dict) else {}
    return [k for k, v in defaults.items() if k in sec and not _same(sec[k], v)]


def fig6_panels(cfg: dict[str, Any], defaults: dict[str, Any]) -> list[str]:
    """The Fig. 6 panels a run's config.yaml puts it in: a MoDP-policy run whose ``modp:`` section equals
    modp.yaml's except in the panel's own key (``num_prototypes`` for (a), ``gamma`` for (b)); an ablation (another
    key differs) is in neither, MoDP itself in both."""
    sec = cfg.get("modp")
    if (
        cfg.get("policy") != "modp"
        or not isinstance(sec, dict)
        or not all(k in sec for k in ("num_prototypes", "gamma"))
    ):
        return []
    differs = set(_modp_differs(cfg, defaults))
    return [panel for panel, (key, *_) in FIG6_PANELS.items() if differs <= {key}]


def fig6_points(runs: list[RunRecord]) -> dict[str, Any]:
    """Fig. 6 from the MoDP-policy runs of seed 0 of one mode (finetune when a variant of Fig. 6, a method other
    than ``modp``, ran there; else scratch): per panel the points (x read from the run's config.yaml; success = the
    run's 21-task average with the Wilson 95% interval of all its episodes), sorted by x."""
    defaults = modp_defaults()
    seed0 = [(r, _config(r.path)) for r in runs if r.seed == FIG6_SEED]
    placed = [(r, cfg, fig6_panels(cfg, defaults)) for r, cfg in seed0]
    variants = {r.mode for r, _, panels in placed if panels and r.method != "modp"}
    mode = "finetune" if "finetune" in variants else "scratch"
    panels: dict[str, Any] = {}
    for panel, (key, *_) in FIG6_PANELS.items():
        points = []
        for r, cfg, where in placed:
            if r.mode != mode or panel not in where:
                continue
            k = sum(c["successes_once"] for c in r.cells.values())
            n = sum(c["episodes"] for c in r.cells.values())
            low, high = wilson_interval(k, n)
            sec = cfg["modp"]
            points.append({"panel": panel, "method": r.method, "mode": r.mode, "seed": r.seed,
                           "num_prototypes": sec["num_prototypes"], "gamma": sec["gamma"], "success": _run_average(r),
                           "low": low, "high": high, "episodes": n, "tasks": len(r.cells)})  # fmt: skip
        points.sort(key=lambda p: (float(p[key]), p["method"]))
        panels[panel] = {"x": key, "default": PAPER_FIG6_DEFAULTS[key], "points": points, "drawn": len(points) >= 2}
    left_out = sorted(
        f"{r.method} ({', '.join(f'modp.{k}' for k in _modp_differs(cfg, defaults))})"
        for r, cfg, where in placed
        if r.mode == mode and cfg.get("policy") == "modp" and not where
    )
    return {"mode": mode, "seed": FIG6_SEED, "defaults": {k: defaults[k] for k, *_ in FIG6_PANELS.values()},
            "panels": panels, "left_out": left_out}  # fmt: skip


def fig6_png(fig6: dict[str, Any], panel: str, prov: dict) -> bytes:
    """One panel of Fig. 6: success (Wilson 95% error bars) against K or γ, the paper's default dashed."""
    key, _, xlabel, symbol = FIG6_PANELS[panel]
    info = fig6["panels"][panel]
    pts = info["points"]
    x = np.array([float(p[key]) for p in pts])
    y = np.array([p["success"] for p in pts])
    err = [y - np.array([p["low"] for p in pts]), np.array([p["high"] for p in pts]) - y]
    fig = new_figure((6.0, 4.2))
    ax = fig.subplots()
    ax.errorbar(x, y, yerr=err, fmt="o-", color=METHOD_COLOR["modp"], ecolor="black", capsize=3, label="MoDP (ours)")
    default = float(info["default"])
    ax.axvline(default, ls="--", color="gray", label=f"paper default ({symbol} = {info['default']})")
    if panel == "gamma":  # 0.01 ... 0.2: evenly spread on a log axis
        ax.set_xscale("log")
        ax.minorticks_off()
    ticks = sorted({*x.tolist(), default})
    ax.set_xticks(ticks, [f"{t:g}" for t in ticks])
    ax.set_xlabel(xlabel)
    ax.set_ylabel(f"success rate, average over the tasks (seed {fig6['seed']})")
    ax.set_ylim(0, 1.05)
    title = f"Fig. 6 ({'a' if panel == 'prototypes' else 'b'}): MoDP against {symbol} — MetaWorld {fig6['mode']}"
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    return figure_png(fig, title, prov, dpi=120)


def fig6_items(fig6: dict[str, Any]) -> list[Table | str]:
    """Fig. 6 in leaderboard.md: a table per drawn panel, a "not run" line per panel with fewer than 2 points."""
    why = "a Fig. 6 variant ran there" if fig6["mode"] == "finetune" else "no Fig. 6 variant ran in finetune"
    items: list[Table | str] = [
        f"From the MoDP-policy runs of the {fig6['mode']} mode ({why}), seed {fig6['seed']}; "
        "K (`modp.num_prototypes`) and γ (`modp.gamma`) are read from each run's config.yaml. Panel (a): the runs "
        f"at the default γ = {fig6['defaults']['gamma']}, panel (b): at the default K = "
        f"{fig6['defaults']['num_prototypes']} (baselines/modp.yaml), every other `modp.*` setting as modp.yaml. "
        "Success: the run's average over the tasks, Wilson 95% interval over all its episodes."
    ]
    for panel, (key, name, xlabel, symbol) in FIG6_PANELS.items():
        info = fig6["panels"][panel]
        letter = "a" if panel == "prototypes" else "b"
        if not info["drawn"]:
            items.append(
                f"Fig. 6 ({letter}), success against {symbol}: not run ({len(info['points'])} point(s); needs 2; "
                "`STAGE=fig6 bash scripts/metaworld_sweep.sh`)."
            )
            continue
        rows = [[p["method"], str(p[key]), _ours({"rate": p["success"], "low": p["low"], "high": p["high"]}),
                 str(p["episodes"])] for p in info["points"]]  # fmt: skip
        notes = [f"`{name}`; the points in fig6.csv. The paper's default ({symbol} = {info['default']}) dashed."]
        cols = ["Method", symbol, "success [95%]", "episodes"]
        items.append(Table(f"Fig. 6 ({letter}): success against {xlabel}", cols, rows, notes))
    if fig6["left_out"]:
        items.append(
            "MoDP-policy runs of this mode and seed in neither panel (another `modp.*` setting differs from "
            f"modp.yaml): {', '.join(fig6['left_out'])}."
        )
    return items


def fig6_csv_rows(fig6: dict[str, Any]) -> list[dict[str, Any]]:
    rows = []
    for info in fig6["panels"].values():
        for p in info["points"] if info["drawn"] else ():
            rows.append({k: (f"{p[k]:.4f}" if k in ("success", "low", "high") else p[k]) for k in FIG6_FIELDS})
    return rows


# ---- MoDP's mechanism check ------------------------------------------------------------------------------------


def mechanism_rows(runs: list[RunRecord]) -> list[dict[str, Any]]:
    """Every MoDP-policy run with a ``mechanism`` in its metrics.json: success under the learned, uniform and
    wrong-pair routing (Wilson 95%), whether the routing acts, and the prototypes' agent / env NMI with chance."""
    out = []
    for r in sorted(runs, key=lambda r: (MODES.index(r.mode) if r.mode in MODES else len(MODES), r.mode, r.method,
                                         r.seed)):  # fmt: skip
        if not r.mechanism or _config(r.path).get("policy", "modp") != "modp":
            continue
        m = r.mechanism
        row: dict[str, Any] = {"mode": r.mode, "method": r.method, "seed": r.seed}
        for name in ("learned", "uniform", "wrong_pair"):
            v = m.get(name) if isinstance(m.get(name), dict) else {}
            row[name] = {k: v.get(k) for k in ("success", "ci95", "successes", "episodes")} if "ci95" in v else None
        row["routing_acts"] = m.get("routing_acts")
        diag = m.get("diagnostics_train") if isinstance(m.get("diagnostics_train"), dict) else {}
        for part in ("agent", "env"):
            p = diag.get(f"{part}_purity") if isinstance(diag.get(f"{part}_purity"), dict) else {}
            row[f"{part}_nmi"], row[f"{part}_nmi_chance"] = p.get("nmi"), p.get("nmi_chance")
        out.append(row)
    return out


def mechanism_table(rows: list[dict[str, Any]]) -> Table:
    """MoDP's mechanism check per MetaWorld run (as the grid's, :func:`modp_bench.report.grid.mechanism_table`)."""

    out = []
    for r in rows:
        routings = [routing_text(r[name]) for name in ("learned", "uniform", "wrong_pair")]
        nmis = [nmi_text(r[f"{part}_nmi"], r[f"{part}_nmi_chance"]) for part in ("agent", "env")]
        out.append([r["mode"], r["method"], str(r["seed"]), *routings, routing_verdict(r["routing_acts"]), *nmis])
    notes = [
        "Success over all evaluation episodes of the run's tasks under each routing (Wilson 95% interval): the "
        "learned routing, uniform routing over all prototype pairs, and another training task's routing (wrong "
        "pair). The routing does nothing when the learned and uniform intervals overlap. NMI of the prototype "
        "assignment against the agent / env labels on the training tasks' validation inputs, its chance level "
        "(labels permuted) in brackets; MetaWorld has one robot, so the agent labels are a single class "
        '(docs/metaworld.md, "What plays agent and environment for MoDP").'
    ]
    cols = ["mode", "method", "seed", "learned", "uniform", "wrong pair", "routing", "agent NMI", "env NMI"]
    return Table("MoDP's mechanism check", cols, out, notes, left=3)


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
    "MoDP's curve continues after the steps of its HPT π_base)"
)


def _label(method: str, mode: str) -> str:
    return f"{METHOD_LABEL.get(method, method)} {mode}"


def _column(c: dict, ours: str = "") -> str:
    return f"{c['label']}{ours}" + ("" if c["runs"] else " (not run)")


def _paper_head(mode: str) -> str:
    return f"paper ({PAPER_TRUNK})" if mode == "finetune" else "paper"


def _seeds(seeds: list[int]) -> str:
    return f"{len(seeds)} ({','.join(map(str, seeds))})" if seeds else "0"


def _ours(x: dict | None) -> str:
    return MISSING if x is None or x["rate"] is None else format_estimate(Estimate(x["rate"], x["low"], x["high"], ""))


def _paper(value: float | None) -> str:
    return MISSING if value is None else f"{value:.2f}"


def table1_columns(table: dict) -> list[dict]:
    """The columns Table 1 shows (not the ablations of Table 3 nor the variants of Fig. 6)."""
    return [c for c in table["columns"] if c["in_table1"]]


def table1(table: dict) -> Table:
    """Table 1: a row per task, the Average row and the seeds each column pooled; ours and the paper's figure per
    column; notes on averages, trunks, unequal training and columns not run."""
    cols = table1_columns(table)
    head = ["Task (paper → MetaWorld 3.1.1)"]
    for c in cols:
        head += [_column(c, " — ours"), _paper_head(c["mode"])]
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
    seeds = ["Seeds pooled"]
    for c in cols:
        seeds += [_seeds(c["seeds"]), MISSING]
    notes = _table1_notes(cols, table["tasks"])
    return Table("MetaWorld MT21: the paper's Table 1", head, [*rows, avg, seeds], notes)


def _trunk_notes(cols: list[dict]) -> list[str]:
    """Per finetune column with runs: the trunk file(s) its runs start from, what they are, and whether frozen."""
    notes = []
    for c in cols:
        if c["mode"] != "finetune" or not c["runs"]:
            continue
        by_file: dict[tuple[str | None, str], list[int]] = {}
        frozen = [r["seed"] for r in c["runs"] if r["trunk"]["freeze_trunk"]]
        for r in c["runs"]:
            by_file.setdefault((r["trunk"]["init"], r["trunk"]["evidence"]), []).append(r["seed"])
        files = "; ".join(
            f"`{init}` ({evidence}) in seed{'s' if len(s) > 1 else ''} {','.join(map(str, s))}"
            for (init, evidence), s in by_file.items()
        )
        if len(frozen) == len(c["runs"]):
            freeze = "frozen in every run (`freeze_trunk: true`)"
        elif not frozen:
            freeze = "trained with the rest in every run (`freeze_trunk: false`)"
        else:
            freeze = f"frozen in seed(s) {','.join(map(str, frozen))} only"
        tail = (
            ""
            if PRETRAINED_HERE in c["label"]
            else f'; not labelled "{PRETRAINED_HERE}": not every run\'s trunk is a modp-bench checkpoint'
        )
        notes.append(f"{c['label']}: trunk {files}; {freeze}{tail}.")
    if any(c["mode"] == "finetune" for c in cols):
        notes.append(
            f"paper ({PAPER_TRUNK}): the paper's finetune columns start from HPT-Base, the trunk HPT's authors "
            f'pretrained; a column "{PRETRAINED_HERE}" starts from the trunk this project pretrained on the 29 '
            "MT50 tasks outside Table 1 (docs/metaworld.md)."
        )
    return notes


def _table1_notes(cols: list[dict], tasks: list[str]) -> list[str]:
    notes = [
        f"{c['label']}: {a['tasks']} tasks, interval: {a['interval']}; paper: {a['paper_note']}."
        for c in cols
        if (a := c["average"]) and a["rate"] is not None
    ]
    notes += _trunk_notes(cols)
    labels = {(c["method"], c["mode"]): c["label"] for c in cols}
    steps = {(c["method"], c["mode"]): {r["total_steps"] for r in c["runs"]} for c in cols if c["runs"]}
    on_base = {(c["method"], c["mode"]) for c in cols if any(r["total_steps"] > r["train_steps"] for r in c["runs"])}
    for (method, mode), total in steps.items():
        hpt = steps.get(("hpt", mode))
        if (method, mode) not in on_base or not hpt or total == hpt:
            continue
        peers = [labels[(m, md)] for (m, md), t in steps.items() if md == mode and t == total and m != method]
        advice = (
            f"{', '.join(peers)} saw as many steps in all: compare with {'it' if len(peers) == 1 else 'them'}"
            if peers
            else "the equal-compute control is `modp-bench run --suite metaworld --method hpt-equal-steps`"
        )
        notes.append(
            f"**Unequal training:** {labels[(method, mode)]} weights saw {'/'.join(map(str, sorted(total)))} "
            f"optimiser steps (its own plus its base run's), {labels[('hpt', mode)]} "
            f"{'/'.join(map(str, sorted(hpt)))}; {advice} (docs/metaworld.md)."
        )
    not_run = [c["label"] for c in cols if not c["runs"]]
    if not_run:
        notes.append(
            f"Not run: {', '.join(not_run)} (only the paper's figures are shown). The finetune columns start "
            "from a pretrained trunk, frozen: `STAGE=pretrain bash scripts/metaworld_sweep.sh` makes one here, "
            "`STAGE=table1` runs the columns (or `modp-bench run --suite metaworld --method hpt|modp --init PATH "
            "--freeze-trunk` with a trunk file of your own)."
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
            rows.append([c["label"], *map(str, counts), num(tm.get("train_s")),
                         num(tm.get("eval_s")), f"`{r['command']}` (commit `{r['commit']}`)"])  # fmt: skip
    return Table("Runs", cols, rows, [STEPS_NOTE], align="lrlrrrrrl")


def summary_table(table: dict) -> Table:
    """For the terminal: each Table-1 column's Average, ours beside the paper's, with Table 1's notes."""
    rows = []
    cols = table1_columns(table)
    for c in cols:
        a = c["average"]
        rows.append([_column(c), _seeds(c["seeds"]), str(a["tasks"] if a else 0), _ours(a),
                     _paper(a["paper"] if a else None)])  # fmt: skip
    notes = [*_table1_notes(cols, table["tasks"]), "Per task: leaderboard.md (Table 1)."]
    title = "MetaWorld MT21: the average of the paper's Table 1 (success rate, 95% intervals)"
    return Table(title, ["column", "seeds", "tasks", "ours", "paper"], rows, notes)


def _section(title: str, items: list[Table | str]) -> list[str]:
    """A ``##`` heading, then the items; a Table whose title is the heading's is printed without it."""
    parts = [f"## {title}\n"]
    for x in items:
        if isinstance(x, Table):
            parts.append(table_markdown(replace(x, title="") if x.title == title else x))
        else:
            parts.append(f"{x}\n")
    return parts


def markdown_text(table: dict, extra: dict[str, Any], prov: dict) -> str:
    """The heading and text, Table 1 with its notes, the paired differences, the Table-3 block, Fig. 6, MoDP's
    mechanism check, the runs, and the provenance footer; ``extra``: :func:`report_parts`."""
    from ..provenance import markdown_footer

    t1, runs = table1(table), runs_table(table)
    notes = "".join(f"- {n}\n" for n in t1.notes)
    parts = [
        INTRO,
        table_markdown(replace(t1, title="", notes=[])),
        f"Average row: ours is the mean over the tasks of that column;\n{notes}",
        *_section((paired := paired_table(extra["paired"])).title, [paired]),
        *_section((t3 := table3_table(extra["table3"])).title, [t3]),
        *_section("Fig. 6: the number of prototypes and the mask threshold", fig6_items(extra["fig6"])),
    ]
    if extra["mechanism"]:
        parts += _section((mech := mechanism_table(extra["mechanism"])).title, [mech])
    figures = ", ".join(f"`{n}`" for n in extra.get("fig6_files", ()))
    figures_note = FIGURES_NOTE + (f"; {figures} (Fig. 6, above)." if figures else ".")
    parts += [
        "## Runs\n",
        table_markdown(replace(runs, title="", notes=[])),
        *(f"{n}\n" for n in (*runs.notes, figures_note)),
    ]
    return "\n".join(parts) + markdown_footer(prov)


CSV_FIELDS = ("task", "paper_task", "method", "mode", "seeds", "episodes", "successes", "success_once", "ci_low",
              "ci_high", "paper", "table", "label", "seed_list", "interval", "baseline", "difference")  # fmt: skip


def _f4(x: float | None) -> str | None:
    return None if x is None else f"{x:.4f}"


def csv_rows(table: dict, extra: dict[str, Any]) -> list[dict[str, Any]]:
    """``table`` "table1": a row per task and Table-1 column (a column not run: the paper's figure only), then the
    column's average; "paired": a row per paired difference (``difference`` with its interval in ``ci_low`` /
    ``ci_high``); "table3": a row per Table-3 method in the block's mode (``paper``: Table 3's figure)."""

    def row(task: str, paper_task: str, c: dict, x: dict, seeds: list[int], interval: str | None) -> dict[str, Any]:
        f4 = [_f4(x.get(k)) for k in ("rate", "low", "high", "paper")]
        counts = (len(seeds), x.get("episodes"), x.get("successes"))
        out = dict(zip(CSV_FIELDS, (task, paper_task, c["method"], c["mode"], *counts, *f4), strict=False))
        return out | {"table": "table1", "label": c["label"], "seed_list": " ".join(map(str, seeds)),
                      "interval": interval, "baseline": None, "difference": None}  # fmt: skip

    rows = []
    for c in table1_columns(table):
        for t in table["tasks"]:
            x = c["cells"].get(t) or {"paper": paper_value(t, c["method"], c["mode"])}
            rows.append(row(t, V3_TO_PAPER[t], c, x, x.get("seed_list", []), "wilson 95%" if "rate" in x else None))
        if c["average"]:
            rows.append(row("average", "Average", c, c["average"], c["seeds"], c["average"]["interval"]))
    blank = dict.fromkeys(CSV_FIELDS)
    for p in extra["paired"]:
        rows.append(blank | {"task": "average", "paper_task": "Average", "method": p["method"], "mode": p["mode"],
                             "seeds": len(p["seeds"]), "ci_low": _f4(p["low"]), "ci_high": _f4(p["high"]),
                             "table": "paired", "label": f"{p['method']} − {p['baseline']}",
                             "seed_list": " ".join(map(str, p["seeds"])), "interval": p["interval"],
                             "baseline": p["baseline"], "difference": _f4(p["value"])})  # fmt: skip
    block = extra["table3"]
    for r in block["rows"]:
        a = r["average"] or {}
        rows.append(blank | {"task": "average", "paper_task": "Average", "method": r["method"],
                             "mode": block["mode"], "seeds": len(r["seeds"]), "success_once": _f4(a.get("rate")),
                             "ci_low": _f4(a.get("low")), "ci_high": _f4(a.get("high")),
                             "paper": _f4(r["paper_table3"]), "table": "table3", "label": r["label"],
                             "seed_list": " ".join(map(str, r["seeds"])),
                             "interval": a.get("interval", "not run")})  # fmt: skip
    return rows


def report_parts(table: dict, runs: list[RunRecord]) -> dict[str, Any]:
    """Everything beside Table 1: the paired differences, the Table-3 block, Fig. 6's points and the mechanism
    check rows (from ``runs``, the runs ``table`` was built from)."""
    return {
        "paired": paired_differences(runs),
        "table3": table3_block(table),
        "fig6": fig6_points(runs),
        "mechanism": mechanism_rows(runs),
    }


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
    tasks, cols = table["tasks"], [c for c in table1_columns(table) if c["runs"]]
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
        label = f"{c['label']} (ours)"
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
    """Write leaderboard.md/.csv/.json, table1_success.png, loss_curves.png and (with 2 or more points in a panel)
    fig6_prototypes.png, fig6_gamma.png and fig6.csv, and print the averages; returns the table (the JSON's
    ``tasks`` and ``columns``)."""
    from rich.console import Console

    from ..provenance import collect

    out_dir = Path(out) if out is not None else DEFAULT_OUT
    found = find_runs(Path(runs) if runs is not None else DEFAULT_RUNS)
    table = build_table(found)
    extra = report_parts(table, found)
    prov = collect()
    shown = {(c["method"], c["mode"]) for c in table1_columns(table)}
    curves = loss_curves_png([r for r in found if (r.method, r.mode) in shown], prov)
    fig6 = extra["fig6"]
    fig6_files = {FIG6_PANELS[p][1]: fig6_png(fig6, p, prov) for p, info in fig6["panels"].items() if info["drawn"]}
    extra["fig6_files"] = [*fig6_files, *(["fig6.csv"] if fig6_files else [])]
    figures = {"table1_success.png": success_png(table, prov), **({"loss_curves.png": curves} if curves else {}),
               **fig6_files}  # fmt: skip
    payload = {
        "suite": "metaworld",
        "metric": "success_once",
        "tasks": table["tasks"],
        "paper_names": {t: V3_TO_PAPER[t] for t in table["tasks"]},
        "columns": table["columns"],
        "paired": extra["paired"],
        "table3": extra["table3"],
        "fig6": fig6,
        "mechanism": extra["mechanism"],
        "figures": list(figures),
    }
    files: dict[Path, str | bytes] = {
        out_dir / "leaderboard.md": markdown_text(table, extra, prov),
        out_dir / "leaderboard.csv": csv_text(CSV_FIELDS, csv_rows(table, extra), prov),
        out_dir / "leaderboard.json": json_text(payload, prov),
        **{out_dir / name: png for name, png in figures.items()},
    }
    if fig6_files:
        files[out_dir / "fig6.csv"] = csv_text(FIG6_FIELDS, fig6_csv_rows(fig6), prov)
    write_files(files)
    console = console or Console()
    console.print(table_rich(summary_table(table)))
    console.print(table_rich(paired_table(extra["paired"])))
    console.print(f"wrote {', '.join(str(p) for p in files)}", markup=False)
    return table
