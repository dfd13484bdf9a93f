"""Per-run costs of a runs folder: train and evaluation time, training throughput and the run's averages.

Reads every complete ``<protocol>/<group>/<method>/seed<k>/metrics.json`` under ``--runs`` (``timing`` and the
averages ``run`` writes) and prints a Markdown table, one row per run, plus the totals per method; this is the
per-run table of docs/training.md ("The published canonical sweep").

    python scripts/run_costs.py [--runs results/runs] [--protocol canonical]
"""

from __future__ import annotations

import argparse
import sys
from collections import defaultdict
from pathlib import Path

from modp_bench.provenance import collect, markdown_footer
from modp_bench.run_folder import METRICS, complete_metrics

GROUPS = ("in-domain", "cross-agent", "cross-env", "cross-domain")
METHODS = ("hpt", "hpt-equal-steps", "modp", "mlp", "oracle", "expert")


def rows(runs: Path, protocol: str) -> list[dict]:
    out = []
    for path in sorted((runs / protocol).glob(f"*/*/seed*/{METRICS}")):
        m = complete_metrics(path.parent)
        if m is None:
            continue
        t = m.get("timing", {})
        out.append(
            {
                "group": m["group"],
                "method": m["method"],
                "seed": m["seed"],
                "train_s": float(t.get("train_s", 0.0)),
                "samples_per_s": float(t.get("samples_per_s", 0.0)),
                "eval_s": float(t.get("eval_s", 0.0)),
                "eval_steps_per_s": float(t.get("eval_env_steps_per_s", 0.0)),
                "once": m["avg_success_once"],
                "at_end": m["avg_success_at_end"],
            }
        )

    def key(r: dict) -> tuple:
        g = GROUPS.index(r["group"]) if r["group"] in GROUPS else len(GROUPS)
        me = METHODS.index(r["method"]) if r["method"] in METHODS else len(METHODS)
        return (g, me, r["method"], r["seed"])

    return sorted(out, key=key)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=Path, default=Path("results/runs"))
    parser.add_argument("--protocol", default="canonical")
    args = parser.parse_args(argv)
    table = rows(args.runs, args.protocol)
    if not table:
        print(f"error: {args.runs / args.protocol}: no complete run folders", file=sys.stderr)
        return 2
    print(
        "| group | method | seed | train_s | samples/s | eval_s | eval env steps/s | train + eval "
        "| avg success_once / at_end |"
    )
    print("|---|---|---:|---:|---:|---:|---:|---:|---|")
    per_method: dict[str, list[float]] = defaultdict(list)
    for r in table:
        total = r["train_s"] + r["eval_s"]
        per_method[r["method"]].append(total)
        print(
            f"| {r['group']} | {r['method']} | {r['seed']} | {r['train_s']:.0f} | {r['samples_per_s']:.0f} | "
            f"{r['eval_s']:.0f} | {r['eval_steps_per_s']:.0f} | {total / 60:.1f} min | "
            f"{r['once']:.2f} / {r['at_end']:.2f} |"
        )
    print()
    for method, totals in per_method.items():
        print(
            f"- {method}: {len(totals)} run(s), train + eval {min(totals) / 60:.1f}–{max(totals) / 60:.1f} min, "
            f"sum {sum(totals) / 60:.0f} min"
        )
    print(f"- all: {sum(map(sum, per_method.values())) / 60:.0f} min of train + eval")
    cmd = " ".join(["python scripts/run_costs.py", *(sys.argv[1:] if argv is None else argv)])
    print(markdown_footer(collect(cmd)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
