"""The pipeline computes what it computed: tiny hpt, mlp and modp runs through ``run``, ``sweep`` and ``report``
give the metrics of tests/data/golden_metrics.json (``python tests/golden.py`` wrote them), timing and
provenance aside."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from golden import GOLDEN, METHODS, method_args, metrics_of
from helpers import collect_tiny, run_args, run_cli


def _close(a, b, where: str = "") -> None:
    """``a`` (now) equals ``b`` (golden), floats to 1e-6 relative (the same code and inputs; a last-digit
    difference of another BLAS), with the same keys."""
    if isinstance(a, dict) and isinstance(b, dict):
        assert set(a) == set(b), f"{where}: keys {sorted(a)} != {sorted(b)}"
        for k in b:
            _close(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, list) and isinstance(b, list):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _close(x, y, f"{where}[{i}]")
    elif isinstance(a, float) or isinstance(b, float):
        assert math.isclose(a, b, rel_tol=1e-6, abs_tol=1e-9), f"{where}: {a} != {b}"
    else:
        assert a == b, f"{where}: {a!r} != {b!r}"


@pytest.mark.sim
@pytest.mark.slow
def test_run_sweep_and_report_give_the_golden_metrics(tiny, tmp_path: Path) -> None:
    golden = json.loads(GOLDEN.read_text())
    collect_tiny(tiny, "a4:e4,a4:e5,a5:e4")
    for method in METHODS:
        r = run_cli(*run_args(tiny, method), *method_args(method))
        assert r.returncode == 0, r.stderr[-3000:]
        _close(metrics_of(tiny["out"], method), golden[method], method)
    mech = metrics_of(tiny["out"], "modp")["mechanism"]  # the routing check of every MoDP run
    for name in ("learned", "uniform", "wrong_pair"):
        assert mech[name]["episodes"] == 2 and 0 <= mech[name]["success"] <= 1 and len(mech[name]["ci95"]) == 2
        assert mech[name]["action_loss_train"] > 0
    assert isinstance(mech["routing_acts"], bool) and mech["variant_info"]["wrong_pair_of"]["a5:e5"] == "a4:e4"
    assert {"nmi", "nmi_chance", "purity", "purity_chance"} <= set(mech["diagnostics_train"]["agent_purity"])
    assert "routing" in r.stdout and "mechanism check" in r.stdout

    # the same runs through the sweep: each a child `run` with the sweep's options (MoDP's own --set keys in a
    # second sweep, whose base run the first one finished)
    swept = tmp_path / "swept"
    inputs = ["--grid", str(tiny["grid"]), "--splits", str(tiny["splits"]), "--demos", str(tiny["demos"])]
    for methods in ("hpt,mlp", "modp"):
        sets = [a for a in method_args(methods) if a != "--set"]
        steps = sets[sets.index("--steps") + 1]
        sets = [f"train.steps={steps}"] + [a for a in sets if "=" in a]
        sweep = ["sweep", "--methods", methods, "--groups", "cross-domain", "--seeds", "0", "--out", str(swept)]
        sweep += [*inputs, "--episodes", "2", *[x for s in sets for x in ("--set", s)]]
        r = run_cli(*sweep)
        assert r.returncode == 0, (r.stdout[-3000:], r.stderr[-3000:])
    for method in METHODS:
        _close(metrics_of(swept, method), golden[method], method)

    # report pools exactly those runs
    out = tmp_path / "report"
    r = run_cli("report", "--runs", str(tiny["out"]), "--out", str(out))
    assert r.returncode == 0, r.stderr[-3000:]
    rows = json.loads((out / "leaderboard.json").read_text())
    text = json.dumps(rows)
    for method in METHODS:
        assert f'"{method}"' in text
    md = (out / "leaderboard.md").read_text()
    assert "MoDP's mechanism check" in md and "| Cross-Domain | modp | 0 |" in md
