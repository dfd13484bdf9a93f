"""The settings x groups x methods table of docs/interface.md, from run folders.

Each ``--runs LABEL=DIR`` names a runs folder (``<protocol>/<group>/<method>/seed<k>/metrics.json``); every
complete run in it becomes a row: its interface, the seed set its episodes came from (``selection`` or
``evaluation``), the commit it ran at, and per group the average success_once over the held-out cells with the
per-cell counts.

    python scripts/interface_table.py --runs per-agent=results/selection/per-agent \\
        --runs shared=results/selection/shared --runs leaderboard=results/runs [--seed 0]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from modp_bench.provenance import collect, doc_footer

GROUPS = ("in-domain", "cross-agent", "cross-env", "cross-domain")


def table(sources: list[tuple[str, Path]], protocol: str, seed: int) -> list[str]:
    rows: dict[tuple[str, str, str, str, str], dict[str, dict]] = {}
    for label, root in sources:
        for path in sorted((root / protocol).glob(f"*/*/seed{seed}/metrics.json")):
            m = json.loads(path.read_text())
            if not m.get("complete"):
                continue
            steps = m.get("train_steps", 0)
            commit = str(m.get("provenance", {}).get("commit") or "-")[:7]
            key = (label, str(m.get("interface") or "-"), str(m.get("eval_seeds", "evaluation")), m["method"], commit)
            rows.setdefault(key, {})[m["group"]] = {"avg": m["avg_success_once"], "cells": m["cells"], "steps": steps}
    out = [
        "| runs | interface | episodes | method | commit | " + " | ".join(GROUPS) + " |",
        "|---|---|---|---|---|" + "---|" * len(GROUPS),
    ]
    for (label, iface, seeds, method, commit), by_group in sorted(rows.items()):
        cols = []
        for g in GROUPS:
            if g not in by_group:
                cols.append("–")
                continue
            r = by_group[g]
            counts = ", ".join(f"{c['successes_once']}" for c in r["cells"].values())
            cols.append(f"**{r['avg']:.2f}** ({counts})")
        out.append(f"| {label} | {iface} | {seeds} | {method} | {commit} | " + " | ".join(cols) + " |")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", action="append", required=True, help="LABEL=DIR, repeatable")
    ap.add_argument("--protocol", default="canonical")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    sources = []
    for item in args.runs:
        label, sep, d = item.partition("=")
        if not sep or not Path(d).is_dir():
            print(f"--runs {item}: expected LABEL=DIR with an existing DIR", file=sys.stderr)
            return 2
        sources.append((label, Path(d)))
    lines = table(sources, args.protocol, args.seed)
    print("\n".join(lines))
    print()
    print(
        f"Average success_once over each group's held-out cells, seed {args.seed}, 30 episodes per cell; in "
        "brackets the successes per held-out cell, in the split's order."
    )
    print(doc_footer(collect(), "docs/interface.md"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
