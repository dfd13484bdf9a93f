"""The headroom table of docs/interface.md ("The informative setting: a headroom rule").

For each candidate setting (interface x protocol) it reads the seed-0 runs of hpt, mlp and the oracle under
``results/headroom/<interface>/<protocol>/<group>/<method>/seed0/`` (selection episodes), and writes
results/headroom/headroom.md and headroom.csv: HPT's headroom (the share of held-out cells with success_once in
[0.15, 0.85]), each group's averages, the |HPT - MLP| gap per group, whether the oracle is >= 0.9 in every group,
and which complete candidate the rule calls informative.

    python scripts/headroom_table.py [--runs results/headroom] [--out results/headroom]
"""

from __future__ import annotations

import argparse
import csv
import functools
import json
from pathlib import Path

from modp_bench import provenance
from modp_bench.grid.config import load_grid
from modp_bench.report.leaderboard import HEADROOM_BAND
from modp_bench.report.paper import GROUP_ORDER
from modp_bench.splits import make_split

INTERFACES = ("shared", "per-agent", "proprio")
PROTOCOLS = ("canonical", "paper", "block")
METHODS = ("hpt", "mlp", "oracle")
LOW, HIGH = HEADROOM_BAND
ORACLE_BAR = 0.9
#: The headroom a board needs to rank methods at the paper's margins (the issue's bar).
MIN_HEADROOM = 0.3


@functools.cache
def same_split_as_canonical(protocol: str, group: str) -> bool:
    """Whether ``protocol``'s seed-0 split of ``group`` has canonical's training and test cells (then the
    canonical run is that experiment, and the table reads it)."""
    if protocol == "canonical":
        return False
    grid = load_grid()
    a, b = make_split(grid, protocol, group, 0), make_split(grid, "canonical", group, 0)
    return sorted(a.test) == sorted(b.test) and sorted(a.train) == sorted(b.train)


def load(runs: Path, interface: str, protocol: str, group: str, method: str) -> dict | None:
    if same_split_as_canonical(protocol, group):
        protocol = "canonical"
    path = runs / interface / protocol / group / method / "seed0" / "metrics.json"
    try:
        m = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if m.get("complete") is not True or m.get("eval_seeds") != "selection" or m.get("interface") != interface:
        return None
    return m


def candidate(runs: Path, interface: str, protocol: str) -> dict:
    """One candidate's row: per group and method the held-out average, HPT's cells, and the rule's figures."""
    row: dict = {"interface": interface, "protocol": protocol, "groups": {}, "missing": []}
    hpt_cells: list[float] = []
    for group in GROUP_ORDER:
        g: dict = {}
        for method in METHODS:
            m = load(runs, interface, protocol, group, method)
            if m is None:
                row["missing"].append(f"{group}/{method}")
                continue
            g[method] = float(m["avg_success_once"])
            if method == "hpt":
                g["hpt_cells"] = {k: float(c["success_once"]) for k, c in m["cells"].items()}
                hpt_cells += list(g["hpt_cells"].values())
        row["groups"][group] = g
    mid = [x for x in hpt_cells if LOW <= x <= HIGH]
    row["cells"] = len(hpt_cells)
    row["mid_cells"] = len(mid)
    row["headroom"] = len(mid) / len(hpt_cells) if hpt_cells else None
    gaps = [abs(g["hpt"] - g["mlp"]) for g in row["groups"].values() if "hpt" in g and "mlp" in g]
    row["mean_gap"] = sum(gaps) / len(gaps) if gaps else None
    oracle = [g.get("oracle") for g in row["groups"].values()]
    row["oracle_ok"] = all(o is not None and o >= ORACLE_BAR for o in oracle)
    row["complete"] = not row["missing"]
    return row


def fmt(x: float | None) -> str:
    return "—" if x is None else f"{x:.2f}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=Path, default=Path("results/headroom"))
    ap.add_argument("--out", type=Path, default=Path("results/headroom"))
    args = ap.parse_args()
    rows = [candidate(args.runs, i, p) for i in INTERFACES for p in PROTOCOLS]
    eligible = [r for r in rows if r["complete"] and r["oracle_ok"]]
    chosen = max(eligible, key=lambda r: (r["headroom"], r["mean_gap"] or 0.0), default=None)
    lines = [
        "# Headroom of the candidate settings (selection episodes, training seed 0)\n",
        'The rule (docs/interface.md, "The informative setting: a headroom rule"), fixed before these runs: '
        f"headroom = share of held-out cells where HPT's success_once is in [{LOW}, {HIGH}]; the informative setting "
        f"has the most headroom among the complete candidates whose oracle is >= {ORACLE_BAR} in every group (ties: "
        "the larger mean |HPT - MLP| gap). Group cells: HPT / MLP / oracle averages over the held-out cells.\n",
        "| interface | protocol | headroom | mid cells | "
        + " | ".join(GROUP_ORDER)
        + " | mean HPT−MLP gap | oracle ≥ 0.9 everywhere | complete |",
        "|---|---|---:|---:|" + "---|" * len(GROUP_ORDER) + "---:|---|---|",
    ]
    for r in rows:
        groups = [
            " / ".join(fmt(r["groups"][g].get(m)) for m in METHODS) if r["groups"].get(g) else "—" for g in GROUP_ORDER
        ]
        lines.append(
            f"| {r['interface']} | {r['protocol']} | {fmt(r['headroom'])} | {r['mid_cells']}/{r['cells']} | "
            + " | ".join(groups)
            + f" | {fmt(r['mean_gap'])} | {'yes' if r['oracle_ok'] else 'no'} | "
            + ("yes" if r["complete"] else f"no ({len(r['missing'])} runs missing)")
            + " |"
        )
    lines.append("")
    complete = all(r["complete"] for r in rows)
    if chosen is None:
        lines.append(
            "No candidate's oracle is >= 0.9 in every group: no setting is informative by the rule."
            if complete
            else "Not every candidate is complete yet, and none of the complete ones qualifies: no setting is chosen."
        )
    else:
        name = f"`{chosen['interface']}` × `{chosen['protocol']}` (headroom {fmt(chosen['headroom'])})"
        if not complete:
            lines.append(f"Not every candidate is complete yet: no setting is chosen. Leading so far: {name}.")
        else:
            lines.append(f"**Informative setting: {name}.**")
        if chosen["headroom"] < MIN_HEADROOM:
            lines.append(f"Its headroom is below {MIN_HEADROOM}: no candidate so far gives the board the headroom "
                         "it needs (docs/interface.md).")  # fmt: skip
    shared = [f"{p} {g}" for p in PROTOCOLS for g in GROUP_ORDER if same_split_as_canonical(p, g)]
    if shared:
        lines.append(
            f"Read from the canonical runs (same training and test cells as canonical's split): {', '.join(shared)}."
        )
    lines.append("\n## HPT per held-out cell\n")
    for r in rows:
        for g in GROUP_ORDER:
            cells = r["groups"].get(g, {}).get("hpt_cells")
            if cells:
                text = ", ".join(f"{k} {v:.2f}" for k, v in sorted(cells.items()))
                lines.append(f"- {r['interface']} × {r['protocol']}, {g}: {text}")
    args.out.mkdir(parents=True, exist_ok=True)
    prov = provenance.collect()
    (args.out / "headroom.md").write_text("\n".join(lines) + "\n" + provenance.markdown_footer(prov))
    with (args.out / "headroom.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["interface", "protocol", "group", "hpt", "mlp", "oracle", "headroom", "complete"])
        for r in rows:
            for g in GROUP_ORDER:
                x = r["groups"].get(g, {})
                w.writerow([r["interface"], r["protocol"], g, x.get("hpt"), x.get("mlp"), x.get("oracle"),
                            r["headroom"], r["complete"]])  # fmt: skip
    print(f"wrote {args.out / 'headroom.md'} and headroom.csv")


if __name__ == "__main__":
    main()
