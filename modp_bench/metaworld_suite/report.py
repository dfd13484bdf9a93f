"""``modp-bench report --suite metaworld``: the paper's Table 1 from finished MetaWorld runs, with Fig. 3's loss
curves.

Reads ``<runs>/<mode>/<method>/seed<k>/metrics.json`` (``"suite": "metaworld"``, ``"complete": true``) and
``train_log.csv``, and writes ``<out>/leaderboard.md``, ``.csv``, ``.json``, ``table1_success.png`` and
``loss_curves.png``. Rows are tasks (paper name and the v3 name we ran), columns are method × mode (HPT/MoDP ×
finetune/scratch, as Table 1), each "ours" column beside the paper's figure for the same column.

A task's rate pools the episodes of every seed (``k`` successes of ``n`` episodes) with the 95% Wilson interval
(:func:`modp_bench.stats.pooled_rate`). The Average row is the mean over tasks of those rates: with two or more
seeds its interval is the seed bootstrap of :func:`modp_bench.stats.seed_bootstrap_mean`; with one seed it is the
Wilson interval of all episodes together (equal episodes per task make that mean the overall proportion).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from ..errors import BenchError
from ..run_folder import CONFIG, METRICS
from .tasks import MT21, PAPER_AVERAGE, PAPER_COLUMNS, V3_TO_PAPER, paper_value

DEFAULT_RUNS = Path("results/metaworld/runs")  # under the current folder (docs/architecture.md)
DEFAULT_OUT = Path("results/metaworld")
MODES = ("finetune", "scratch")
METHOD_LABEL = {"hpt": "HPT", "modp": "MoDP", "mlp": "MLP", "hpt-equal-steps": "HPT at MoDP's total steps"}
# Fig. 3's colours: MoDP red, HPT green.
METHOD_COLOR = {"hpt": "tab:green", "modp": "tab:red"}


# ---- loading -------------------------------------------------------------------------------------------------


def find_runs(runs: Path) -> list[dict]:
    """Complete MetaWorld runs under ``runs``; each dict is the metrics.json plus ``_dir``."""
    runs = Path(runs)
    if not runs.is_dir():
        raise BenchError(
            "no MetaWorld runs folder: run `modp-bench run --suite metaworld --method hpt` first", runs, "--runs"
        )
    found = []
    for path in sorted(runs.glob(f"*/*/seed*/{METRICS}")):
        try:
            m = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise BenchError(f"unreadable metrics.json ({exc})", path, "metrics") from None
        if not isinstance(m, dict) or m.get("suite") != "metaworld":
            raise BenchError("not a MetaWorld run (suite != 'metaworld')", path, "suite")
        if not m.get("complete"):
            continue
        for key in ("method", "mode", "seed", "cells"):
            if key not in m:
                raise BenchError(f"missing field {key!r}", path, key)
        m["_dir"] = str(path.parent)
        found.append(m)
    if not found:
        raise BenchError(
            "no complete MetaWorld runs (metrics.json with complete: true) under this folder", runs, "--runs"
        )
    return found


def _column_order(cols: set[tuple[str, str]]) -> list[tuple[str, str]]:
    paper = [c for c in PAPER_COLUMNS if c in cols]
    rest = sorted(c for c in cols if c not in PAPER_COLUMNS)
    return paper + rest


def build_table(runs: list[dict]) -> dict:
    """Per (method, mode) column: per-task pooled rates with intervals, the average, and the paper's figures."""
    from ..stats import pooled_rate, seed_bootstrap_mean, wilson_interval

    by_col: dict[tuple[str, str], list[dict]] = {}
    for r in runs:
        by_col.setdefault((r["method"], r["mode"]), []).append(r)
    tasks = [t for t in MT21 if any(t in r["cells"] for r in runs)]
    extra = sorted({t for r in runs for t in r["cells"]} - set(MT21))
    if extra:
        raise BenchError(f"tasks outside Table 1 in runs: {', '.join(extra)}", runs[0]["_dir"], "cells")
    columns = []
    # Every Table-1 column appears (ours "not run" where no run exists), plus any other method found.
    for method, mode in _column_order(set(by_col) | set(PAPER_COLUMNS)):
        col_runs = sorted(by_col.get((method, mode), []), key=lambda r: r["seed"])
        cells = {}
        for t in tasks:
            k = sum(int(r["cells"][t]["successes_once"]) for r in col_runs if t in r["cells"])
            n = sum(int(r["cells"][t]["episodes"]) for r in col_runs if t in r["cells"])
            if n == 0:
                continue
            est = pooled_rate(k, n)
            cells[t] = {
                "successes": k,
                "episodes": n,
                "seeds": sum(1 for r in col_runs if t in r["cells"]),
                "rate": est.value,
                "low": est.low,
                "high": est.high,
                "paper": paper_value(t, method, mode),
            }
        avg = _paper_only_average(tasks, method, mode)
        if cells:
            covered = [t for t in tasks if t in cells]
            full = [r for r in col_runs if all(t in r["cells"] for t in covered)]
            if len(full) >= 2:
                import numpy as np

                s = np.array([[r["cells"][t]["successes_once"] for t in covered] for r in full])
                e = np.array([[r["cells"][t]["episodes"] for t in covered] for r in full])
                est = seed_bootstrap_mean(s, e)
                value, low, high, how = est.value, est.low, est.high, est.method
            else:
                value = sum(cells[t]["rate"] for t in covered) / len(covered)
                k = sum(cells[t]["successes"] for t in covered)
                n = sum(cells[t]["episodes"] for t in covered)
                low, high = wilson_interval(k, n)
                how = "wilson 95% over all episodes (one seed)"
            paper_avg, paper_how = _paper_average(covered, method, mode)
            avg = {
                "rate": value,
                "low": low,
                "high": high,
                "interval": how,
                "tasks": len(covered),
                "paper": paper_avg,
                "paper_note": paper_how,
            }
        columns.append(
            {
                "method": method,
                "mode": mode,
                "seeds": [r["seed"] for r in col_runs],
                "runs": [_run_summary(r, runs) for r in col_runs],
                "cells": cells,
                "average": avg,
            }
        )
    return {"tasks": tasks, "columns": columns}


def _paper_average(tasks: list[str], method: str, mode: str) -> tuple[float | None, str]:
    rows = [paper_value(t, method, mode) for t in tasks]
    if not rows or any(p is None for p in rows):
        return None, "no paper column"
    if len(tasks) == len(MT21):
        return PAPER_AVERAGE[PAPER_COLUMNS.index((method, mode))], "as printed in Table 1"
    return sum(rows) / len(rows), f"mean of Table 1 over these {len(tasks)}"


def _paper_only_average(tasks: list[str], method: str, mode: str) -> dict | None:
    paper, note = _paper_average(tasks, method, mode)
    if paper is None:
        return None
    return {"rate": None, "low": None, "high": None, "interval": "not run", "tasks": 0, "paper": paper,
            "paper_note": note}  # fmt: skip


def _run_summary(r: dict, runs: list[dict]) -> dict:
    prov = r.get("provenance", {})
    before = _step_offset(r, runs)
    return {
        "dir": _rel(r["_dir"]),
        "method": r["method"],
        "mode": r["mode"],
        "seed": r["seed"],
        "profile": r.get("profile"),
        "train_steps": r.get("train_steps"),
        "base_steps": before,
        "total_steps": int(r.get("train_steps") or 0) + before,
        "demos_per_task": r.get("demos_per_task"),
        "timing": r.get("timing", {}),
        "command": prov.get("command"),
        "commit": prov.get("commit"),
        "avg_success_once": r.get("avg_success_once"),
    }


def _rel(path: str | Path) -> str:
    p = Path(path).resolve()
    try:
        return str(p.relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(p)


# ---- writing -------------------------------------------------------------------------------------------------


def _label(method: str, mode: str) -> str:
    return f"{METHOD_LABEL.get(method, method)} {mode}"


def _fmt(rate: float | None, low: float | None = None, high: float | None = None) -> str:
    if rate is None:
        return "—"
    if low is None or high is None:
        return f"{rate:.2f}"
    return f"{rate:.2f} [{low:.2f}, {high:.2f}]"


def write_markdown(table: dict, path: Path, footer: str) -> None:
    cols = table["columns"]
    head = ["Task (paper → MetaWorld 3.1.1)"]
    for c in cols:
        head += [f"{_label(c['method'], c['mode'])} — ours" + ("" if c["runs"] else " (not run)"), "paper"]
    lines = [
        "# MetaWorld MT21: the paper's Table 1, reproduced",
        "",
        "Success rate = fraction of evaluation episodes with `info['success']` at any step (an episode ends at its",
        "first success or at 500 steps), pooled over seeds, with the 95% Wilson interval in brackets.",
        "Each **ours** column is our run; the **paper** column beside it is the paper's Table 1 for the same method",
        "and training mode (transcribed, not re-measured). The paper ran MetaWorld v2 tasks; MetaWorld 3.1.1 has",
        "only v3 (docs/metaworld.md).",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "|".join(["---"] + ["---:"] * (len(head) - 1)) + "|",
    ]
    for t in table["tasks"]:
        row = [f"{V3_TO_PAPER[t]} → {t}"]
        for c in cols:
            cell = c["cells"].get(t)
            if cell is None:
                row += ["—", _fmt(paper_value(t, c["method"], c["mode"]))]
            else:
                row += [_fmt(cell["rate"], cell["low"], cell["high"]), _fmt(cell["paper"])]
        lines.append("| " + " | ".join(row) + " |")
    avg_row = ["**Average**"]
    for c in cols:
        a = c["average"]
        ours = f"**{_fmt(a['rate'], a['low'], a['high'])}**" if a and a["rate"] is not None else "—"
        avg_row += [ours, _fmt(a["paper"] if a else None)]
    lines.append("| " + " | ".join(avg_row) + " |")
    lines += ["", "Average row: ours is the mean over the tasks of that column;"]
    for c in cols:
        a = c["average"]
        if a and a["rate"] is not None:
            lines.append(
                f"- {_label(c['method'], c['mode'])}: {a['tasks']} tasks, interval: {a['interval']}; "
                f"paper: {a['paper_note']}."
            )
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
        lines.append(
            f"- **Unequal training:** {_label(method, mode)} weights saw {'/'.join(map(str, sorted(total)))} "
            f"optimiser steps (its own plus its base run's), HPT {mode} {'/'.join(map(str, sorted(hpt)))}; "
            f"{advice} (docs/metaworld.md)."
        )
    not_run = [_label(c["method"], c["mode"]) for c in cols if not c["runs"]]
    if not_run:
        lines.append(
            f"- Not run: {', '.join(not_run)} (only the paper's figures are shown). The finetune columns need a "
            "pretrained HPT trunk file: `modp-bench run --suite metaworld --method hpt|modp --init PATH "
            "--freeze-trunk`."
        )
    if len(table["tasks"]) == len(MT21):
        lines.append(
            "- The paper's printed averages (0.53 / 0.79 / 0.68 / 0.84) are shown as printed; the means of its rows "
            "are " + " / ".join(f"{_paper_row_mean(m, md):.3f}" for m, md in PAPER_COLUMNS) + "."
        )
    lines += [
        "",
        "## Runs",
        "",
        "| column | seed | profile | own steps | total steps | demos/task | train s | eval s | command |",
        "|---|---:|---|---:|---:|---:|---:|---:|---|",
    ]
    for c in cols:
        for r in c["runs"]:
            tm = r["timing"] or {}
            lines.append(
                f"| {_label(c['method'], c['mode'])} | {r['seed']} | {r['profile']} | {r['train_steps']} | "
                f"{r['total_steps']} | {r['demos_per_task']} | {_num(tm.get('train_s'))} | {_num(tm.get('eval_s'))} | "
                f"`{r['command']}` (commit `{r['commit']}`) |"
            )
    lines += [
        "",
        "*own steps*: the run's optimiser steps; *total steps*: including those of the HPT π_base a MoDP run starts "
        "from (MoDP is built on a trained HPT policy, docs/metaworld.md), i.e. every step its weights have seen. "
        "*commit*: the checkout when the run wrote metrics.json (`-dirty`: with uncommitted changes in tracked "
        "files).",
        "",
        "Figures: `table1_success.png` (ours vs paper per task); `loss_curves.png` (like the paper's Fig. 3: each "
        "method's imitation loss on training batches and on the held-out validation episodes per logged step; "
        "MoDP's curve continues after the steps of its HPT π_base).",
    ]
    path.write_text("\n".join(lines) + "\n" + footer)


def _paper_row_mean(method: str, mode: str) -> float:
    return sum(paper_value(t, method, mode) for t in MT21) / len(MT21)


def _nan(x: float | None) -> float:
    return math.nan if x is None else x


def _num(x) -> str:
    return "—" if x is None else f"{float(x):.0f}"


def write_csv(table: dict, path: Path) -> None:
    import pandas as pd

    rows = []
    for c in table["columns"]:
        for t in table["tasks"]:
            cell = c["cells"].get(t)
            if cell is None:  # a column not run: the paper's figure only
                cell = {"seeds": 0, "episodes": None, "successes": None, "rate": None, "low": None, "high": None}
                cell["paper"] = paper_value(t, c["method"], c["mode"])
            rows.append(
                {
                    "task": t,
                    "paper_task": V3_TO_PAPER[t],
                    "method": c["method"],
                    "mode": c["mode"],
                    "seeds": cell["seeds"],
                    "episodes": cell["episodes"],
                    "successes": cell["successes"],
                    "success_once": cell["rate"],
                    "ci_low": cell["low"],
                    "ci_high": cell["high"],
                    "paper": cell["paper"],
                }
            )
        a = c["average"]
        if a:
            rows.append(
                {
                    "task": "average",
                    "paper_task": "Average",
                    "method": c["method"],
                    "mode": c["mode"],
                    "seeds": len(c["seeds"]) or None,
                    "episodes": None,
                    "successes": None,
                    "success_once": a["rate"],
                    "ci_low": a["low"],
                    "ci_high": a["high"],
                    "paper": a["paper"],
                }
            )
    df = pd.DataFrame(rows)
    for col in ("seeds", "episodes", "successes"):
        df[col] = df[col].astype("Int64")
    df.to_csv(path, index=False, float_format="%.4f")


def _policy_of(run_dir: Path) -> str | None:
    import yaml

    try:
        return (yaml.safe_load((Path(run_dir) / CONFIG).read_text()) or {}).get("policy")
    except (OSError, ValueError):
        return None


def load_loss_curves(run_dir: Path):
    """A run's imitation-loss curves: DataFrame ``step``, ``train`` (every logged step) and ``val`` (validation
    steps, NaN elsewhere), or None without a train_log.csv.

    ``train`` is train_log.csv's ``action_loss`` (HPT: equal to ``loss``). ``val`` comes from
    ``val_action_loss.csv`` (the imitation loss on the held-out episodes); for an HPT run without that file it is
    ``val_loss``, which for HPT is the same quantity. MoDP's ``val_loss`` includes λ·L_AEPD and is not used.
    """
    import pandas as pd

    run_dir = Path(run_dir)
    path = run_dir / "train_log.csv"
    if not path.exists():
        return None
    df = pd.read_csv(path)
    if "step" not in df.columns or "loss" not in df.columns:
        raise BenchError("train_log.csv needs columns step and loss", path, "columns")
    out = pd.DataFrame({"step": df["step"], "train": df["action_loss"] if "action_loss" in df else df["loss"]})
    out["val"] = float("nan")
    val_path = run_dir / "val_action_loss.csv"
    if val_path.exists():
        v = pd.read_csv(val_path).drop_duplicates("step", keep="last").set_index("step")["val_action_loss"]
        out["val"] = out["step"].map(v)
    elif _policy_of(run_dir) == "hpt" and "val_loss" in df:
        out["val"] = pd.to_numeric(df["val_loss"], errors="coerce")
    return out


def _step_offset(run: dict, runs: list[dict]) -> int:
    """Steps a run's policy was trained before its own log starts: a method with a ``base_method`` (MoDP on its
    HPT π_base) continues from it, so its curve is drawn after the base run's steps (the x axis counts every
    optimiser step the weights have seen)."""
    import yaml

    try:
        cfg = yaml.safe_load((Path(run["_dir"]) / CONFIG).read_text()) or {}
    except (OSError, ValueError):
        return 0
    base = cfg.get("base_method")
    if not base:
        return 0
    for r in runs:
        if r["method"] == base and r["mode"] == run["mode"] and r["seed"] == run["seed"]:
            return int(r.get("train_steps") or 0)
    return 0


def plot_loss_curves(runs: list[dict], path: Path) -> bool:
    """Training (dashed) and validation (solid) imitation loss per logged step for each method, one panel per
    mode, with an inset on the later half of training (as Fig. 3); see :func:`load_loss_curves`. Returns False
    when no run has a log."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    curves = []
    for r in sorted(runs, key=lambda r: (r["mode"], r["method"], r["seed"])):
        df = load_loss_curves(Path(r["_dir"]))
        if df is not None and len(df):
            df = df.copy()
            df["step"] = df["step"] + _step_offset(r, runs)
            curves.append((r, df))
    if not curves:
        return False
    modes = [m for m in MODES if any(r["mode"] == m for r, _ in curves)] + sorted(
        {r["mode"] for r, _ in curves} - set(MODES)
    )
    fig, axes = plt.subplots(1, len(modes), figsize=(7.0 * len(modes), 4.4), squeeze=False)
    for ax, mode in zip(axes[0], modes, strict=True):
        inset = ax.inset_axes([0.5, 0.45, 0.46, 0.42])
        here = [(r, df) for r, df in curves if r["mode"] == mode]
        last = max(float(df["step"].max()) for _, df in here)
        first = min(float(df["step"].min()) for _, df in here)
        cut = first + (last - first) / 2
        for r, df in here:
            color = METHOD_COLOR.get(r["method"])
            name = f"{METHOD_LABEL.get(r['method'], r['method'])} s{r['seed']}"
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
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return True


def plot_success(table: dict, path: Path) -> None:
    """Per-task success of the columns that were run (ours with Wilson interval, the paper's as black ticks)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    tasks, cols = table["tasks"], [c for c in table["columns"] if c["runs"]]
    x = np.arange(len(tasks))
    width = 0.8 / max(len(cols), 1)
    fig, ax = plt.subplots(figsize=(max(6.0, 0.6 * len(tasks) + 2), 4.5))
    for j, c in enumerate(cols):
        xs = x - 0.4 + width * (j + 0.5)
        rate = np.array([c["cells"].get(t, {}).get("rate", math.nan) for t in tasks])
        low = np.array([c["cells"].get(t, {}).get("low", math.nan) for t in tasks])
        high = np.array([c["cells"].get(t, {}).get("high", math.nan) for t in tasks])
        paper = np.array([_nan(paper_value(t, c["method"], c["mode"])) for t in tasks], dtype=float)
        color = METHOD_COLOR.get(c["method"])
        alpha = 1.0 if c["mode"] == "scratch" else 0.55
        ax.bar(xs, rate, width, color=color, alpha=alpha, label=f"{_label(c['method'], c['mode'])} (ours)")
        ax.errorbar(xs, rate, yerr=[rate - low, high - rate], fmt="none", ecolor="black", lw=0.8, capsize=2)
        ax.scatter(xs, paper, marker="_", s=120, color="black", zorder=3)
    ax.scatter([], [], marker="_", s=120, color="black", label="paper (Table 1)")
    ax.set_xticks(x)
    ax.set_xticklabels([t.removesuffix("-v3") for t in tasks], rotation=60, ha="right", fontsize=8)
    ax.set_ylim(0, 1.22)  # room for the legend above the bars
    ax.set_yticks([0, 0.2, 0.4, 0.6, 0.8, 1.0])
    ax.set_ylabel("success rate (any step)")
    ax.set_title("MetaWorld MT21: ours (bars, 95% Wilson) vs the paper's Table 1 (black ticks)")
    ax.legend(fontsize=7, ncol=len(cols) + 1, loc="upper center")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def report_metaworld(runs: Path | None, out: Path | None) -> dict:
    """Write leaderboard.md/.csv/.json, table1_success.png and loss_curves.png; returns the table."""
    from ..provenance import collect, markdown_footer

    runs_dir = Path(runs) if runs is not None else DEFAULT_RUNS
    out_dir = Path(out) if out is not None else DEFAULT_OUT
    found = find_runs(runs_dir)
    table = build_table(found)
    out_dir.mkdir(parents=True, exist_ok=True)
    prov = collect()
    has_curves = plot_loss_curves(found, out_dir / "loss_curves.png")
    plot_success(table, out_dir / "table1_success.png")
    write_markdown(table, out_dir / "leaderboard.md", markdown_footer(prov))
    write_csv(table, out_dir / "leaderboard.csv")
    payload = {
        "suite": "metaworld",
        "metric": "success_once",
        "tasks": table["tasks"],
        "paper_names": {t: V3_TO_PAPER[t] for t in table["tasks"]},
        "columns": table["columns"],
        "figures": ["table1_success.png"] + (["loss_curves.png"] if has_curves else []),
        "provenance": prov,
    }
    (out_dir / "leaderboard.json").write_text(json.dumps(payload, indent=1))
    return table
