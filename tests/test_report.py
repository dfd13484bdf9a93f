"""`modp-bench report` on synthetic run folders: numbers, intervals, layout, mixing rules, missing runs."""

from __future__ import annotations

import io
import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml
from PIL import Image
from rich.console import Console
from typer.testing import CliRunner

from modp_bench import report as rp
from modp_bench import stats
from modp_bench.cli import app
from modp_bench.errors import BenchError
from modp_bench.runtime import REPO_ROOT
from modp_bench.suites import get_suite

Z = 1.959963984540054  # Phi^-1(0.975)


def wilson(k: int, n: int) -> tuple[float, float]:
    """Wilson score interval written out from its formula (independent of scipy)."""
    centre = (k + Z * Z / 2) / (n + Z * Z)
    half = Z / (n + Z * Z) * math.sqrt(k * (n - k) / n + Z * Z / 4)
    return centre - half, centre + half


def fmt(v: float, lo: float, hi: float) -> str:
    return f"{v:.2f} [{lo:.2f}, {hi:.2f}]"


def write_run(
    root: Path,
    method: str,
    seed: int,
    cells: dict[str, tuple[int, int, int]],
    group: str = "cross-domain",
    protocol: str = "canonical",
    grid_hash: str = "gridA",
    split_hash: str = "splitA",
    commit: str = "c0ffee",
    complete: bool = True,
    profile: str = "quick",
    demos: object = None,
    mechanism: dict | None = None,
) -> Path:
    """A run folder as docs/architecture.md fixes it; cells: key -> (episodes, successes_once, successes_at_end)."""
    d = root / protocol / group / method / f"seed{seed}"
    d.mkdir(parents=True, exist_ok=True)
    metrics = {
        "suite": "grid",
        "method": method,
        "group": group,
        "protocol": protocol,
        "seed": seed,
        "grid_hash": grid_hash,
        "split_hash": split_hash,
        "profile": profile,
        "train_steps": 100,
        "cells": {
            k: {
                "episodes": n,
                "successes_once": a,
                "successes_at_end": b,
                "success_once": a / n,
                "success_at_end": b / n,
            }
            for k, (n, a, b) in cells.items()
        },
        "avg_success_once": float(np.mean([a / n for n, a, _ in cells.values()])),
        "avg_success_at_end": float(np.mean([b / n for n, _, b in cells.values()])),
        "timing": {"train_s": 60.0, "eval_s": 30.0, "samples_per_s": 1.0},
        "provenance": {"command": "test", "commit": commit, "versions": {}, "machine": {}, "date": "2026-01-01"},
        "complete": complete,
    }
    if demos is not None:
        metrics["provenance"]["demos"] = demos
    if mechanism is not None:
        metrics["mechanism"] = mechanism
    (d / "metrics.json").write_text(json.dumps(metrics))
    return d


HPT = {
    0: {"a4:e4": (30, 15, 12), "a5:e5": (30, 3, 3)},
    1: {"a4:e4": (30, 18, 10), "a5:e5": (30, 6, 5)},
    2: {"a4:e4": (30, 12, 12), "a5:e5": (30, 0, 0)},
}


@pytest.fixture()
def runs(tmp_path: Path) -> Path:
    root = tmp_path / "runs"
    for seed, cells in HPT.items():
        write_run(root, "hpt", seed, cells)
    write_run(root, "modp", 0, {"a4:e4": (30, 21, 20), "a5:e5": (30, 9, 6)})
    write_run(root, "modp", 1, {"a4:e4": (30, 24, 20), "a5:e5": (30, 12, 9)})
    write_run(root, "expert", 0, {"a4:e4": (30, 30, 30), "a5:e5": (30, 29, 28)})
    return root


def run_report(runs: Path, out: Path) -> tuple[rp.Leaderboard, str]:
    buf = io.StringIO()
    console = Console(file=buf, width=250)
    lb = rp.report_grid(runs, out, console, command="modp-bench report (test)", splits_dir=REPO_ROOT / "splits")
    return lb, buf.getvalue()


def test_wilson_matches_formula_and_known_values():
    for k, n in [(0, 30), (1, 30), (15, 30), (29, 30), (30, 30), (45, 90), (7, 13)]:
        lo, hi = stats.wilson_interval(k, n)
        elo, ehi = wilson(k, n)
        assert lo == pytest.approx(max(0.0, elo), abs=1e-12) and hi == pytest.approx(min(1.0, ehi), abs=1e-12)
    # textbook value: 15/30 -> [0.3315, 0.6685]; 0/30 -> upper bound z^2 / (n + z^2)
    assert [round(x, 4) for x in stats.wilson_interval(15, 30)] == [0.3315, 0.6685]
    assert stats.wilson_interval(0, 30)[1] == pytest.approx(Z * Z / (30 + Z * Z), abs=1e-12)
    with pytest.raises(ValueError):
        stats.wilson_interval(3, 0)
    with pytest.raises(ValueError):
        stats.wilson_interval(31, 30)


def test_seed_bootstrap_properties():
    s = np.array([[15, 3], [18, 6], [12, 0]])
    e = np.full_like(s, 30)
    est = stats.seed_bootstrap_mean(s, e)
    assert est.value == pytest.approx(0.3)
    # With equal episodes the statistic is the mean of the resampled seeds' averages (0.3, 0.4, 0.2); each
    # all-one-seed resample has probability 1/27 > 2.5%, so the percentile bounds are the extreme seeds.
    assert (est.low, est.high) == (pytest.approx(0.2), pytest.approx(0.4))
    assert stats.seed_bootstrap_mean(s, e) == est  # fixed RNG seed: reproducible
    same = stats.seed_bootstrap_mean(np.array([[9, 3], [9, 3]]), np.full((2, 2), 30))
    assert (same.value, same.low, same.high) == (pytest.approx(0.2), pytest.approx(0.2), pytest.approx(0.2))
    one = stats.seed_bootstrap_mean(np.array([[9, 3]]), np.full((1, 2), 30))
    assert one.value == pytest.approx(0.2) and one.low is None and one.high is None
    # two groups: mean of group means; groups resampled independently
    two = stats.seed_bootstrap_mean([s, np.array([[30], [30]])], [e, np.full((2, 1), 30)])
    assert two.value == pytest.approx((0.3 + 1.0) / 2)
    assert (two.low, two.high) == (pytest.approx(0.6), pytest.approx(0.7))
    with pytest.raises(ValueError):
        stats.seed_bootstrap_mean(np.array([[31]]), np.array([[30]]))


def test_report_numbers_intervals_and_layout(runs: Path, tmp_path: Path):
    out = tmp_path / "out"
    lb, terminal = run_report(runs, out)
    md = (out / "leaderboard.md").read_text()
    data = json.loads((out / "leaderboard.json").read_text())

    # --- hpt, pooled over 3 seeds: 45/90 and 9/90 successes; Avg (0.5 + 0.1) / 2, bootstrap [0.2, 0.4]
    lo1, hi1 = wilson(45, 90)
    lo2, hi2 = wilson(9, 90)
    cd = data["protocols"]["canonical"]["groups"]["cross-domain"]
    assert cd["cells"] == ["a4:e4", "a5:e5"]
    hpt = cd["methods"]["hpt"]
    assert hpt["seeds"] == [0, 1, 2]
    assert hpt["cells"]["a4:e4"]["episodes"] == 90 and hpt["cells"]["a4:e4"]["successes_once"] == 45
    c = hpt["cells"]["a4:e4"]["success_once"]
    assert (c["value"], c["low"], c["high"]) == (0.5, pytest.approx(lo1, abs=1e-12), pytest.approx(hi1, abs=1e-12))
    c = hpt["cells"]["a5:e5"]["success_once"]
    assert (c["value"], c["low"], c["high"]) == (0.1, pytest.approx(lo2, abs=1e-12), pytest.approx(hi2, abs=1e-12))
    end = hpt["cells"]["a4:e4"]["success_at_end"]
    assert end["value"] == pytest.approx(34 / 90) and end["low"] == pytest.approx(wilson(34, 90)[0], abs=1e-12)
    avg = hpt["avg"]["success_once"]
    assert (avg["value"], avg["low"], avg["high"]) == (pytest.approx(0.3), pytest.approx(0.2), pytest.approx(0.4))
    assert "10000 resamples" in avg["interval"]
    # success_at_end Avg: seeds average (15/60, 15/60, 12/60) -> [0.2, 0.25]
    avg_end = hpt["avg"]["success_at_end"]
    assert (avg_end["low"], avg_end["high"]) == (pytest.approx(0.2), pytest.approx(0.25))

    # --- the Markdown table, Table 2 layout: cells then Avg, n/cell, seeds; missing modp seed shown
    assert "| Method | a4:e4 | a5:e5 | Avg | n/cell | seeds |" in md
    assert f"| hpt | {fmt(0.5, lo1, hi1)} | {fmt(0.1, lo2, hi2)} | 0.30 [0.20, 0.40] | 90 | 3 (0,1,2) |" in md
    m_lo, m_hi = wilson(45, 60)
    m2_lo, m2_hi = wilson(21, 60)
    # modp seeds 0, 1: seed averages 0.5 and 0.6 -> bootstrap bounds [0.5, 0.6] (each extreme has p = 1/4)
    assert (
        f"| modp | {fmt(0.75, m_lo, m_hi)} | {fmt(0.35, m2_lo, m2_hi)} | 0.55 [0.50, 0.60] | 60 | 2 (0,1), 1 missing |"
        in md
    )
    e_lo, e_hi = wilson(29, 30)
    assert (
        f"| expert (reference) | {fmt(1.0, *wilson(30, 30))} | {fmt(29 / 30, e_lo, e_hi)} | 0.98 [no CI] | 30 | 1 (0) |"
        in md
    )
    assert f"`modp-bench run --method modp --group cross-domain --protocol canonical --seed 2 --out {runs}`" in md
    # the order of blocks is the paper's: in-domain, cross-agent, cross-env, cross-domain
    pos = [md.index(f"**{t} — protocol canonical**") for t in rp.GROUP_TITLES.values()]
    assert pos == sorted(pos)
    # groups without runs: '—' rows, columns from the committed split file, and the commands for every seed
    split = yaml.safe_load((REPO_ROOT / "splits" / "canonical" / "in-domain.yaml").read_text())
    cells = [f"{a}:{e}" for a, e in split["test"]]
    assert "| Method | " + " | ".join(cells) + " | Avg | n/cell | seeds |" in md
    assert "| hpt | " + " | ".join(["—"] * len(cells)) + " | — | — | 0 |" in md
    # a group with no run at all: one line naming the sweep, not a command per missing run
    assert "No runs in this group (7 missing); `modp-bench sweep --protocol canonical --groups in-domain`" in md
    assert "--group in-domain --protocol canonical --seed" not in md

    # --- the paper's Table 2 as its own block, its cell order, labelled not comparable
    paper = md[md.index("## The paper's Table 2") :]
    assert "not comparable one to one" in paper
    assert "| Method | a3:e3 | a3:e5 | a4:e5 | a4:e3 | a5:e4 | Avg |" in paper
    assert "| HPT | 0.00 | 0.33 | 0.19 | 0.53 | 0.07 | 0.22 |" in paper
    assert "| MoDP | 1.00 | 0.63 | 0.17 | 0.30 | 0.67 | 0.55 |" in paper
    assert "Ablation (Table 3 style)" not in md  # no ablation runs

    # --- CSV: long format with provenance comment lines; same numbers
    csv_text = (out / "leaderboard.csv").read_text()
    assert csv_text.startswith("# generated by: modp-bench report (test)\n# commit: ")
    df = pd.read_csv(out / "leaderboard.csv", comment="#")
    row = df[(df.source == "measured") & (df.method == "hpt") & (df.cell == "a4:e4")].iloc[0]
    assert row.success_once == 0.5 and row.success_once_low == pytest.approx(lo1, abs=1e-12)
    assert row.success_at_end == pytest.approx(34 / 90) and row.episodes == 90 and row.seeds == "0 1 2"
    prow = df[(df.source == "paper-table2") & (df.group == "in-domain") & (df.method == "modp") & (df.cell == "Avg")]
    assert prow.success_once.tolist() == [0.73]

    # --- provenance in every file; one PNG per group with it in the text chunks
    for name in ("leaderboard.md", "leaderboard.json"):
        text = (out / name).read_text()
        assert "modp-bench report (test)" in text and "mani-skill" in text and "accelerator" in text
    assert data["provenance"]["command"] == "modp-bench report (test)"
    for g in rp.GROUP_ORDER:
        info = Image.open(out / f"leaderboard_{g}.png").info
        assert data["provenance"]["commit"] in info["Source"] and "versions:" in info["Description"]

    # --- the terminal shows the same table
    assert "Cross-Domain — protocol canonical" in terminal and "0.30 [0.20, 0.40]" in terminal
    assert "0.98 [no CI]" in terminal  # rich markup must not swallow brackets


def test_mixed_provenance_is_shown_apart(runs: Path, tmp_path: Path):
    # a third hpt seed with other code, a modp seed with another split, one with another grid: never pooled
    write_run(runs, "hpt", 3, {"a4:e4": (30, 30, 30), "a5:e5": (30, 30, 30)}, commit="beef00")
    write_run(runs, "modp", 2, {"a4:e4": (30, 0, 0), "a5:e5": (30, 0, 0)}, split_hash="splitB")
    write_run(runs, "modp", 3, {"a4:e4": (30, 0, 0), "a5:e5": (30, 0, 0)}, grid_hash="gridB")
    out = tmp_path / "out"
    lb, _ = run_report(runs, out)
    data = json.loads((out / "leaderboard.json").read_text())
    main = data["protocols"]["canonical"]
    assert main["cohort"] == {"grid_hash": "gridA", "code_version": "c0ffee", "profile": "quick"}
    cd = main["groups"]["cross-domain"]
    assert cd["split_hash"] == "splitA"
    assert cd["methods"]["hpt"]["seeds"] == [0, 1, 2]  # seed 3 (other code) not pooled
    assert cd["methods"]["hpt"]["cells"]["a4:e4"]["successes_once"] == 45
    assert cd["methods"]["modp"]["seeds"] == [0, 1]
    apart = {(b["code_version"], b["split_hash"], b["grid_hash"]): b for b in data["apart"]}
    assert set(apart) == {("beef00", "splitA", "gridA"), ("c0ffee", "splitB", "gridA"), ("c0ffee", "splitA", "gridB")}
    assert apart[("beef00", "splitA", "gridA")]["differs_in"] == ["code version"]
    assert apart[("c0ffee", "splitB", "gridA")]["differs_in"] == ["split hash"]
    assert apart[("c0ffee", "splitA", "gridB")]["differs_in"] == ["grid hash"]
    assert apart[("beef00", "splitA", "gridA")]["methods"]["hpt"]["seeds"] == [3]
    md = (out / "leaderboard.md").read_text()
    section = md[md.index("## Runs with different provenance") : md.index("## The paper's Table 2")]
    assert "grid gridA, split splitA, code beef00, profile quick (differs in: code version)" in section
    assert "| hpt | 1.00 [0.89, 1.00] | 1.00 [0.89, 1.00] | 1.00 [no CI] | 30 | 1 (3) |" in section
    # the main table still asks for the seeds it lacks under the main provenance
    assert "--method modp --group cross-domain --protocol canonical --seed 2" in md
    assert "--method hpt --group cross-domain --protocol canonical --seed 3" in md


def test_incomplete_runs_are_listed(runs: Path, tmp_path: Path):
    write_run(runs, "modp", 2, {"a4:e4": (30, 1, 1), "a5:e5": (30, 1, 1)}, complete=False)
    (runs / "canonical" / "cross-domain" / "oracle" / "seed0").mkdir(parents=True)
    (runs / "canonical" / "in-domain" / "hpt" / "seed0").mkdir(parents=True)
    (runs / "canonical" / "in-domain" / "hpt" / "seed0" / "metrics.json").write_text('{"complete": tr')
    out = tmp_path / "out"
    lb, _ = run_report(runs, out)
    inc = {
        (x["group"], x["method"], x["seed"]): x
        for x in json.loads((out / "leaderboard.json").read_text())["incomplete"]
    }
    assert set(inc) == {("cross-domain", "modp", 2), ("cross-domain", "oracle", 0), ("in-domain", "hpt", 0)}
    assert inc[("cross-domain", "modp", 2)]["reason"] == "complete: false"
    assert inc[("cross-domain", "oracle", 0)]["reason"].startswith("no metrics.json")
    assert inc[("in-domain", "hpt", 0)]["reason"].startswith("metrics.json unreadable")
    assert inc[("cross-domain", "modp", 2)]["command"] == (
        f"modp-bench run --method modp --group cross-domain --protocol canonical --seed 2 --out {runs}"
    )
    data = json.loads((out / "leaderboard.json").read_text())
    cd = data["protocols"]["canonical"]["groups"]["cross-domain"]
    assert cd["methods"]["modp"]["seeds"] == [0, 1]  # the incomplete seed is not counted
    md = (out / "leaderboard.md").read_text()
    assert "## Incomplete runs" in md and "complete: false" in md
    assert "| oracle (reference) | — | — | — | — | 0 |" in md


def test_ablation_block(runs: Path, tmp_path: Path):
    for i, m in enumerate(rp.ABLATIONS):
        for seed in (0, 1):
            write_run(runs, m, seed, {"a4:e4": (30, 10 + i + seed, 5), "a5:e5": (30, 2 * i, 1)})
    out = tmp_path / "out"
    run_report(runs, out)
    md = (out / "leaderboard.md").read_text()
    block = md[md.index("**Ablation (Table 3 style) — protocol canonical**") :]
    lines = [ln for ln in block.splitlines() if ln.startswith("| ")][:5]
    assert lines[0] == (
        "| Method | Agent-Env Prototypes | Policy Prototypes | L_AEPD | cross-domain Avg | Avg over groups | "
        "Paper Table 3 Avg |"
    )
    assert [ln.split(" | ")[0][2:] for ln in lines[1:]] == [*rp.ABLATIONS, "modp"]
    assert [ln.rstrip(" |").split(" | ")[-1] for ln in lines[1:]] == ["0.58", "0.61", "0.65", "0.68"]
    assert lines[1].startswith("| modp-no-aepd-loss | ✓ | ✓ |  | ")
    # modp-no-aepd-loss: seeds average (10+0)/60 and (11+0)/60 -> pooled 21/120 ... mean of cells
    v = np.mean([21 / 60, 0 / 60])
    assert f"| {v:.2f} [" in lines[1]
    assert "| 0.55 [0.50, 0.60] | 0.55 [0.50, 0.60] | 0.68 |" in lines[4]
    # ablations live in the Table 3 block, not as Table 2 rows
    table2 = md[md.index("**Cross-Domain — protocol canonical**") : md.index("**Ablation")]
    assert "modp-no-" not in table2
    csv_df = pd.read_csv(out / "leaderboard.csv", comment="#")
    assert csv_df[(csv_df.source == "paper-table3")].success_once.tolist() == [0.58, 0.61, 0.65, 0.68]


def test_paper_table_cells_match_the_split_module():
    from modp_bench.splits import PAPER_TABLE2

    for g, (cells, rows) in rp.PAPER_TABLE2.items():
        assert list(cells) == [f"{a}:{e}" for a, e in PAPER_TABLE2[g]]
        for vals in rows.values():
            assert len(vals) == len(cells) + 1
            assert abs(np.mean(vals[:-1]) - vals[-1]) <= 0.006  # the printed Avg is the mean, rounded


def test_bad_metrics_refused_and_nothing_written(runs: Path, tmp_path: Path):
    out = tmp_path / "out"
    bad = write_run(runs, "modp", 2, {"a4:e4": (30, 31, 1), "a5:e5": (30, 1, 1)})
    with pytest.raises(BenchError) as err:
        run_report(runs, out)
    assert err.value.file == str(bad / "metrics.json") and err.value.field == "cells.a4:e4.successes_once"
    assert not out.exists()
    # through the CLI: exit 2, one line naming file and field
    res = CliRunner().invoke(app, ["report", "--runs", str(runs), "--out", str(out)])
    assert res.exit_code == 2
    assert f"{bad / 'metrics.json'}: cells.a4:e4.successes_once: 31 outside [0, 30]" in res.output
    assert not out.exists()
    write_run(runs, "modp", 2, {"a4:e4": (30, 3, 1)})  # a cell missing under the same split hash
    with pytest.raises(BenchError, match="held-out cells"):
        run_report(runs, out)
    m = json.loads((bad / "metrics.json").read_text())
    m["seed"] = 7
    (bad / "metrics.json").write_text(json.dumps(m))
    with pytest.raises(BenchError) as err:
        run_report(runs, out)
    assert err.value.field == "seed"
    with pytest.raises(BenchError) as err:
        get_suite("grid").report(tmp_path / "nope", out)
    assert err.value.field == "--runs"
    with pytest.raises(BenchError) as err:
        get_suite("atari").report(runs, out)
    assert err.value.field == "--suite"


def test_metaworld_suite_is_dispatched(monkeypatch, tmp_path: Path):
    import sys
    import types

    calls = []
    mod = types.ModuleType("modp_bench.metaworld_suite.report")
    mod.report_metaworld = lambda runs, out: calls.append((runs, out))
    monkeypatch.setitem(sys.modules, "modp_bench.metaworld_suite.report", mod)
    get_suite("metaworld").report(None, None)
    get_suite("metaworld").report(tmp_path / "r", tmp_path / "o")
    assert calls == [(Path("results/metaworld/runs"), Path("results/metaworld")), (tmp_path / "r", tmp_path / "o")]


def test_seed0_only_leaderboard_asks_for_the_default_seeds(tmp_path: Path):
    # a sweep that ran only --seeds 0 must still list seeds 1 and 2 of hpt and modp as missing
    root = tmp_path / "runs"
    write_run(root, "hpt", 0, HPT[0])
    write_run(root, "modp", 0, {"a4:e4": (30, 21, 20), "a5:e5": (30, 9, 6)})
    write_run(root, "oracle", 0, {"a4:e4": (30, 25, 20), "a5:e5": (30, 20, 16)})
    out = tmp_path / "out"
    run_report(root, out)
    data = json.loads((out / "leaderboard.json").read_text())
    missing = data["protocols"]["canonical"]["groups"]["cross-domain"]["missing"]
    assert sorted((x["method"], x["seed"]) for x in missing) == [("hpt", 1), ("hpt", 2), ("modp", 1), ("modp", 2)]
    md = (out / "leaderboard.md").read_text()
    assert f"`modp-bench run --method hpt --group cross-domain --protocol canonical --seed 2 --out {root}`" in md
    assert "--method oracle --group cross-domain --protocol canonical --seed 1" not in md


def test_the_pooled_runs_demonstrations_are_compared_per_cell(tmp_path: Path):
    root = tmp_path / "runs"
    cells = {"a4:e4": (30, 15, 12), "a5:e5": (30, 3, 3)}
    write_run(root, "hpt", 0, cells)
    run_report(root, tmp_path / "none")
    assert "Demonstrations" not in (tmp_path / "none" / "leaderboard.md").read_text()  # no run records them
    write_run(root, "hpt", 0, cells, demos={"a1:e4": "a" * 16, "a4:e5": "b" * 16})
    write_run(root, "hpt", 1, cells, demos={"a1:e4": "a" * 16, "a4:e5": "b" * 16, "a5:e4": "c" * 16})
    write_run(root, "expert", 0, cells)
    run_report(root, tmp_path / "same")
    md = (tmp_path / "same" / "leaderboard.md").read_text()
    assert (
        "Demonstrations: the 2 run(s) that record them trained on the same collection; the runs of expert record none."
        in md
    )
    write_run(root, "modp", 0, cells, demos={"a1:e4": "a" * 16, "a4:e5": "d" * 16})
    run_report(root, tmp_path / "differ")
    md = (tmp_path / "differ" / "leaderboard.md").read_text()
    assert "Demonstrations differ between the pooled runs in 1 cell(s) (a4:e5)" in md
    assert "a4:e5: `bbbbbbbb` (hpt seed 0, hpt seed 1), `dddddddd` (modp seed 0)." in md
    write_run(root, "modp", 0, cells, demos=["not", "a", "mapping"])
    with pytest.raises(BenchError) as err:
        run_report(root, tmp_path / "bad")
    assert err.value.field == "provenance.demos" and not (tmp_path / "bad").exists()


def test_split_draws_are_pooled_with_paired_differences(tmp_path: Path):
    """A runs root holding one folder per split draw: the report pools each method over its (draw, seed) runs
    and pairs MoDP with HPT on the runs both made (docs/report.md, "Split draws")."""
    root = tmp_path / "runs"
    avgs = {}  # (draw, method, seed) -> the run's held-out average
    for d, draw in enumerate(("s0", "s1")):
        for seed in (0, 1):
            for method, base in (("hpt", 9), ("modp", 15)):
                k = base + 3 * d + seed
                cells = {"a4:e4": (30, k, k), "a5:e5": (30, k - 6, k - 6)}
                demos = {"a1:e4": "a" * 16, "a2:e5": ("b" if draw == "s0" else "c") * 16}
                mech = {"routing_acts": draw == "s1", "learned": {"success": k / 30, "ci95": [0.1, 0.9]}}
                mech = mech if method == "modp" else None
                write_run(root / draw, method, seed, cells, split_hash=f"split{d}", demos=demos, mechanism=mech)
                avgs[(draw, method, seed)] = np.mean([k / 30, (k - 6) / 30])
    # a Table-3 ablation in one (draw, seed): paired with MoDP where both ran
    write_run(
        root / "s0", "modp-no-policy-prototypes", 0, {"a4:e4": (30, 12, 12), "a5:e5": (30, 6, 6)}, split_hash="split0"
    )
    for draw in ("s0", "s1"):  # each draw's sweep record, where board_sweep.sh writes it
        (root / draw / "canonical" / "sweeps.jsonl").write_text(json.dumps({"wall_s": 60, "command": draw}) + "\n")
    out = tmp_path / "out"
    lb, _ = run_report(root, out)
    pooled = lb.draw_pooled["canonical"]
    assert pooled["draws"] == {"s0": {"cross-domain": "split0"}, "s1": {"cross-domain": "split1"}}
    hpt = pooled["groups"]["cross-domain"]["hpt"]
    want = np.mean([v for (_, m, _), v in avgs.items() if m == "hpt"])
    assert hpt["estimate"].value == pytest.approx(want) and len(hpt["runs"]) == 4
    diff = pooled["paired"]["modp - hpt"]["cross-domain"]
    assert diff["estimate"].value == pytest.approx(6 / 30) and len(diff["pairs"]) == 4
    assert diff["estimate"].low == pytest.approx(6 / 30) and diff["estimate"].high == pytest.approx(6 / 30)
    md = (out / "leaderboard.md").read_text()
    assert "Pooled over split draws — protocol canonical" in md and "Split draws pooled: `s0`, `s1`" in md
    assert "| modp − hpt | 0.20 [0.20, 0.20] (4) |" in md
    assert "- modp − hpt: pairs where modp is ahead / behind / level: Cross-Domain 4 / 0 / 0." in md
    assert "| modp − modp-no-policy-prototypes | 0.10 [no CI] (1) |" in md  # modp at 15 + 9 of 30, ablation 12 + 6
    # four equal differences resolve anything; the single ablation pair has no spread to read
    assert (
        "- modp − hpt: paired t interval Cross-Domain [0.20, 0.20]; detects Cross-Domain 0.00; "
        "the paper's Table-2 margin: Cross-Domain +0.16 needs 2 pairs." in md
    )
    assert "- modp − modp-no-policy-prototypes: paired t interval" not in md
    # the draws trained on two collections of a2:e5 (as on two machines): said over the pooled table
    sweeps = ", ".join(str(root / d / "canonical" / "sweeps.jsonl") for d in ("s0", "s1"))
    assert (
        f"Sweep wall time: 0:02:00 (h:mm:ss) over 2 `modp-bench sweep` invocation(s) that ran 0 run(s), from {sweeps};"
        in md
    )
    # the mechanism check of every draw's MoDP runs, in draw order
    mech = md[md.index("MoDP's mechanism check") :]
    assert (
        "| Group | Method | draw / seed | learned |" in mech
        and "The learned routing acts in 2 of these 4 runs." in mech
    )
    assert mech.index("| modp | s0 / 0 |") < mech.index("| modp | s0 / 1 |") < mech.index("| modp | s1 / 0 |")
    # the headroom rule over both draws' tables (the other draw's block is shown apart for its split hash)
    assert "in 3 of the 4 (draw, held-out cell) pairs of the per-draw tables below (Cross-Domain 3/4)." in md
    assert "in 1 cell(s) (a2:e5)" in md and "a2:e5: `bbbbbbbb` (s0), `cccccccc` (s1) (all draws together)." in md
    data = json.loads((out / "leaderboard.json").read_text())
    paired = data["protocols"]["canonical"]["draw_pooled"]["paired"]["modp - hpt"]["cross-domain"]
    assert paired["value"] == pytest.approx(6 / 30) and (paired["ahead"], paired["behind"]) == (4, 0)
    assert paired["differences"] == pytest.approx([6 / 30] * 4)
    assert paired["resolution"]["margin"] == 0.16 and paired["resolution"]["pairs_needed"] == 2


def test_one_split_draw_pairs_its_methods_over_training_seeds(tmp_path: Path):
    """A runs root of one draw: MoDP − HPT over the seeds both ran in the main tables; a run shown apart (another
    code version) is not paired."""
    root = tmp_path / "runs"
    for seed, (h, m) in enumerate(((6, 9), (12, 18), (9, 9))):
        write_run(root, "hpt", seed, {"a4:e4": (30, h, h), "a5:e5": (30, h, h)})
        write_run(root, "modp", seed, {"a4:e4": (30, m, m), "a5:e5": (30, m, m)})
    write_run(root, "modp", 3, {"a4:e4": (30, 30, 30), "a5:e5": (30, 30, 30)}, commit="other")
    lb, _ = run_report(root, tmp_path / "out")
    assert not lb.draw_pooled
    diff = lb.seed_paired["canonical"]["modp - hpt"]["cross-domain"]
    assert diff["pairs"] == [("", 0), ("", 1), ("", 2)] and diff["differences"] == pytest.approx([0.1, 0.2, 0.0])
    md = (tmp_path / "out" / "leaderboard.md").read_text()
    assert "**Paired differences over training seeds — protocol canonical**" in md
    assert "| modp − hpt | 0.10 [0.00, 0.20] (3) |" in md
    assert "- modp − hpt: pairs where modp is ahead / behind / level: Cross-Domain 2 / 0 / 1." in md
    data = json.loads((tmp_path / "out" / "leaderboard.json").read_text())
    paired = data["protocols"]["canonical"]["seed_paired"]["modp - hpt"]["cross-domain"]
    assert paired["pairs"] == [["", 0], ["", 1], ["", 2]] and paired["resolution"]["margin"] == 0.16


def test_the_report_reads_the_headroom_rule_on_its_main_tables(tmp_path: Path):
    root = tmp_path / "runs"
    # HPT at 3, 4.5 (the band's edges: inside), 25.5 (edge) and 26 of 30 in two groups
    write_run(root, "hpt", 0, {"a4:e4": (30, 3, 3), "a5:e5": (30, 4, 4)}, group="cross-domain")
    write_run(root, "hpt", 1, {"a4:e4": (30, 6, 6), "a5:e5": (30, 5, 5)}, group="cross-domain")
    write_run(root, "hpt", 0, {"a4:e1": (30, 26, 26), "a5:e2": (30, 25, 25)}, group="cross-agent")
    write_run(root, "mlp", 0, {"a4:e1": (30, 15, 15), "a5:e2": (30, 15, 15)}, group="cross-agent")
    lb, _ = run_report(root, tmp_path / "out")
    md = (tmp_path / "out" / "leaderboard.md").read_text()
    assert (
        "HPT's pooled success_once lies in [0.15, 0.85] in 3 of the 4 held-out cells of the tables below "
        "(Cross-Agent-Domain 1/2, Cross-Domain 2/2)." in md
    )
    room = json.loads((tmp_path / "out" / "leaderboard.json").read_text())["protocols"]["canonical"]["headroom"]
    assert room["mid_cells"] == 3 and room["groups"] == {"cross-agent": [1, 2], "cross-domain": [2, 2]}
    assert rp.headroom(lb.protocols["canonical"]["blocks"], "mlp")["mid_cells"] == 2


def test_a_group_without_runs_in_a_root_of_draws_takes_its_cells_from_a_draw_s_split(tmp_path: Path):
    root = tmp_path / "runs"
    cells = {"a4:e4": (30, 3, 3), "a4:e5": (30, 4, 4), "a5:e4": (30, 5, 5), "a5:e5": (30, 6, 6)}
    for draw in ("s0", "s1"):
        write_run(root / draw, "hpt", 0, cells, protocol="block", split_hash=f"split{draw}")
    run_report(root, tmp_path / "out")
    md = (tmp_path / "out" / "leaderboard.md").read_text()
    want = yaml.safe_load((REPO_ROOT / "splits/draws/s0/block/in-domain.yaml").read_text())["test"]
    assert f"No runs yet; held-out cells from {REPO_ROOT / 'splits/draws/s0/block/in-domain.yaml'}." in md
    assert all(f"| {a}:{e} " in md or f"{a}:{e} |" in md for a, e in want)


def test_a_root_of_split_draws_lists_its_missing_draw_seed_runs(tmp_path: Path):
    """Missing runs of a root of split draws are (draw, seed) pairs, each with a command that names the draw's
    splits and folder; no block expects the default seeds of one draw."""
    root = tmp_path / "runs"
    cells = {"a4:e4": (30, 9, 9), "a5:e5": (30, 3, 3)}
    for draw, seed in (("s0", 0), ("s1", 1)):
        write_run(root / draw, "hpt", seed, cells, split_hash=f"split{draw}")
    write_run(root / "s0", "modp", 0, cells, split_hash="splits0")  # MoDP lacks (s1, 1)
    write_run(root / "s0", "mlp", 0, cells, split_hash="splits0")  # the MLP ran in s0 only: (s1, 1) expected
    write_run(root / "s1", "hpt", 1, cells, group="cross-agent", split_hash="x1")
    lb, _ = run_report(root, tmp_path / "out")
    missing = {(x["group"], x["method"], x["draw"], x["seed"]): x["command"] for x in lb.draw_missing["canonical"]}
    assert ("cross-domain", "modp", "s1", 1) in missing and ("cross-domain", "mlp", "s1", 1) in missing
    assert ("cross-agent", "hpt", "s0", 0) in missing and ("cross-domain", "hpt", "s0", 0) not in missing
    assert ("cross-agent", "mlp", "s0", 0) in missing and ("cross-agent", "hpt", "s1", 1) not in missing
    assert missing[("cross-domain", "modp", "s1", 1)] == (
        f"modp-bench run --method modp --group cross-domain --protocol canonical --seed 1 "
        f"--splits splits/draws/s1 --out {root / 's1'}"
    )
    assert all(not b.missing for b in lb.protocols["canonical"]["blocks"])
    md = (tmp_path / "out" / "leaderboard.md").read_text()
    n_s1 = sum(d == "s1" for (_, _, d, _) in missing)  # more than a few: one sweep command for the draw
    assert f"Missing (draw, seed) runs, {len(missing)}:" in md
    assert f"`s1`: {n_s1} runs; `modp-bench sweep --protocol canonical --splits splits/draws/s1 --groups " in md
    data = json.loads((tmp_path / "out" / "leaderboard.json").read_text())
    assert len(data["protocols"]["canonical"]["draw_missing"]) == len(missing)


def test_a_draw_swept_in_some_groups_expects_its_runs_only_there(tmp_path: Path):
    """A draw whose sweep records name only some groups expects nothing in the others; a group a record names
    expects its runs even before any ran; a draw without a record expects every group."""
    root = tmp_path / "runs"
    ca = {"a4:e1": (30, 9, 9), "a5:e2": (30, 3, 3)}
    cd = {"a4:e4": (30, 0, 0), "a5:e5": (30, 1, 1)}

    def record(draw: str, groups: list[str]) -> None:
        jobs = [
            {"group": g, "method": m, "seed": int(draw[1:]), "status": "queued"}
            for g in groups
            for m in ("hpt", "modp")
        ]
        with (root / draw / "canonical" / "sweeps.jsonl").open("a") as f:
            f.write(json.dumps({"wall_s": 60, "command": draw, "jobs": jobs}) + "\n")

    for draw, seed in (("s0", 0), ("s1", 1), ("s2", 2), ("s3", 3)):
        for m in ("hpt", "modp"):
            write_run(root / draw, m, seed, ca, group="cross-agent", split_hash=f"ca{draw}")
    for m in ("hpt", "modp"):
        write_run(root / "s0", m, 0, cd, split_hash="cd0")
    record("s0", ["cross-agent", "cross-domain"])
    record("s1", ["cross-agent"])
    record("s2", ["cross-agent", "cross-domain"])  # its cross-domain runs have not run yet
    # s3 has no record: every group expected
    lb, _ = run_report(root, tmp_path / "out")
    missing = {(x["group"], x["method"], x["draw"], x["seed"]) for x in lb.draw_missing["canonical"]}
    s3 = {(g, m, "s3", 3) for g in ("in-domain", "cross-env", "cross-domain") for m in ("hpt", "modp")}
    assert missing == {("cross-domain", m, "s2", 2) for m in ("hpt", "modp")} | s3
    md = (tmp_path / "out" / "leaderboard.md").read_text()
    assert "Draws per group: Cross-Agent-Domain `s0`, `s1`, `s2`, `s3`; Cross-Domain `s0`." in md
    assert "| hpt | 0.20 [0.20, 0.20] (4) | 0.02 [no CI] (1) |" in md


def test_wilson_interval_is_scipy_s_to_the_last_digit():
    """stats writes the interval out (scipy.stats costs every process seconds to import); scipy is the oracle."""
    from scipy.stats import binomtest

    for n in (*range(1, 31), 90, 180, 1260):
        for k in range(n + 1):
            ci = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
            assert stats.wilson_interval(k, n) == (float(ci.low), float(ci.high)), (k, n)


def test_run_bootstrap_mean():
    est = stats.run_bootstrap_mean([0.2, 0.4, 0.6])
    assert est.value == pytest.approx(0.4) and 0.2 <= est.low < 0.4 < est.high <= 0.6
    assert stats.run_bootstrap_mean([0.5]).low is None
    with pytest.raises(ValueError):
        stats.run_bootstrap_mean([])


def test_paired_resolution():
    """Five pairs 0, 0.1, ..., 0.4: sd = 0.1581; t(0.975, 4) = 2.7764 and t(0.8, 4) = 0.9410 (any t table)."""
    res = stats.paired_resolution([0.0, 0.1, 0.2, 0.3, 0.4], margin=0.1)
    sd = np.sqrt(0.025)
    assert res["sd"] == pytest.approx(sd)
    assert (res["t_low"], res["t_high"]) == pytest.approx(
        (0.2 - 2.7764 * sd / 5**0.5, 0.2 + 2.7764 * sd / 5**0.5), abs=1e-4
    )
    assert res["detectable"] == pytest.approx((2.7764 + 0.9410) * sd / 5**0.5, abs=1e-4)
    # the margin needs n pairs: detectable at n, not at n - 1; about (1.96 + 0.84)² · sd² / 0.1² = 19.6 by z
    from scipy.stats import t

    def detects(n: int) -> float:
        return (t.ppf(0.975, n - 1) + t.ppf(0.8, n - 1)) * sd / n**0.5

    n = res["pairs_needed"]
    assert detects(n) <= 0.1 < detects(n - 1) and 20 <= n <= 24
    assert stats.paired_resolution([0.1]) is None
    assert stats.paired_resolution([0.0, 1.0], margin=1e-3)["pairs_needed"] is None  # beyond MAX_PAIRS
    assert "margin" not in stats.paired_resolution([0.0, 1.0])


def test_paper_protocol_block_shows_table2_beside_ours(runs: Path, tmp_path: Path):
    cells, paper = rp.PAPER_TABLE2["cross-agent"]
    write_run(runs, "hpt", 0, {c: (30, 3 * i, 3 * i) for i, c in enumerate(sorted(cells))}, "cross-agent", "paper")
    run_report(runs, tmp_path / "out")
    md = (tmp_path / "out" / "leaderboard.md").read_text()
    lines = md.splitlines()
    # every paper-protocol group gets the two paper rows (cells from its split file where nothing ran)
    assert sum(line.startswith("| hpt (paper) |") for line in lines) == 4
    assert sum(line.startswith("| modp (paper) |") for line in lines) == 4
    start = next(i for i, line in enumerate(lines) if line.startswith("| Method |") and set(cells) <= set(
        x.strip() for x in line.strip("|").split("|")))  # fmt: skip
    header = lines[start]
    row = next(line for line in lines[start:] if line.startswith("| hpt (paper) |"))
    order = [x.strip() for x in header.strip("|").split("|")][1:-3]  # the block's cells, as ours are shown
    values = [x.strip() for x in row.strip("|").split("|")][1:-2]
    by_cell = dict(zip(cells, paper["hpt"], strict=False))
    assert sorted(order) == sorted(cells)
    assert values == [f"{by_cell[c]:.2f}" for c in order] + [f"{paper['hpt'][-1]:.2f}"]
