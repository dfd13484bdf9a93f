"""The grid leaderboard's tables, Markdown, CSV, JSON and charts, and ``modp-bench report``."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from ..errors import BenchError
from ..stats import (
    BOOTSTRAP_RESAMPLES,
    BOOTSTRAP_SEED,
    CONFIDENCE,
    MAX_PAIRS,
    POWER,
    Estimate,
)
from .leaderboard import (
    Block,
    Leaderboard,
    MethodResult,
    build_leaderboard,
    draw_splits_option,
    group_order,
    headroom,
    method_order,
)
from .paper import ABLATIONS, GROUP_TITLES, NOT_COMPARABLE, PAPER_TABLE2, REFERENCE_METHODS, TABLE3_ROWS
from .render import (
    MISSING,
    Table,
    bar_chart_png,
    csv_text,
    format_estimate,
    json_text,
    nmi_text,
    routing_text,
    routing_verdict,
    table_markdown,
    table_rich,
    write_files,
)
from .runs import RunRecord


def _seeds_text(res: MethodResult | None, missing: int = 0) -> str:
    if res is None:
        return "0"
    text = f"{len(res.seeds)} ({','.join(str(s) for s in res.seeds)})"
    return text + (f", {missing} missing" if missing else "")


def _episodes_text(res: MethodResult | None) -> str:
    if res is None:
        return MISSING
    ns = sorted({c["episodes"] for c in res.cells.values()})
    return str(ns[0]) if len(ns) == 1 else f"{ns[0]}–{ns[-1]}"


def _method_label(method: str) -> str:
    return f"{method} (reference)" if method in REFERENCE_METHODS else method


def block_table(block: Block, title: str) -> Table:
    """Table-2 layout: methods as rows, the held-out cells then Avg as columns, plus n/cell and seeds.

    Main blocks leave the ablations to the Table-3 block; blocks shown apart list every method they hold."""
    cols = ["Method", *block.cells, "Avg", "n/cell", "seeds"]
    methods = method_order(set(block.results) | {x["method"] for x in block.missing} | block.expected_methods)
    if block.main:
        methods = [m for m in methods if m not in ABLATIONS]
    rows = []
    for m in methods:
        res = block.results.get(m)
        n_missing = sum(1 for x in block.missing if x["method"] == m)
        if res is None:
            rows.append([_method_label(m), *[MISSING] * len(block.cells), MISSING, MISSING, "0"])
            continue
        cells = [format_estimate(res.cells[c]["success_once"]) for c in block.cells]
        rows.append(
            [_method_label(m), *cells, format_estimate(res.avg_once), _episodes_text(res), _seeds_text(res, n_missing)]
        )
    notes = []
    paper_rows = _paper_rows(block)
    if paper_rows:
        rows += paper_rows
        notes.append(
            "Paper rows: Table 2 as printed, per cell (its Avg column as printed). The paper's training sets, "
            "demonstrations and episode counts are not ours: beside ours, not comparable one to one."
        )
    if block.cells_source not in ("runs", "none"):
        notes.append(f"No runs yet; held-out cells from {block.cells_source}.")
    elif block.cells_source == "none":
        notes.append("No runs yet and no split file found: held-out cells unknown.")
    elif block.main:
        notes.append(f"Split hash {block.split_hash}; {len(block.runs)} run(s) pooled.")
        demos = demos_note(block.runs)
        if demos:
            notes.append(demos)
    missing = [x for x in block.missing if x["method"] not in ABLATIONS or not block.main]
    if missing and not block.runs:  # a group nobody ran: one line, not a command per missing run
        notes.append(
            f"No runs in this group ({len(missing)} missing); `modp-bench sweep --protocol {block.protocol} "
            f"--groups {block.group}` runs them. The full leaderboard is results/leaderboard.md."
        )
    elif missing:
        notes.append(f"Missing runs (— or fewer seeds), {len(missing)}:")
        notes += [f"`{x['command']}`" for x in missing]
    return Table(title, cols, rows, notes)


def _paper_rows(block: Block) -> list[list[str]]:
    """Table 2's own HPT and MoDP figures for a paper-protocol block whose cells are Table 2's (same set)."""
    if block.protocol != "paper" or block.group not in PAPER_TABLE2:
        return []
    cells, rows = PAPER_TABLE2[block.group]
    if set(cells) != set(block.cells):
        return []
    out = []
    for m, vals in rows.items():
        by_cell = dict(zip(cells, vals, strict=False))
        out.append([f"{m} (paper)", *[f"{by_cell[c]:.2f}" for c in block.cells], f"{vals[-1]:.2f}", MISSING, "paper"])
    return out


def demos_note(runs: Sequence[RunRecord]) -> str:
    """Whether the runs of a block trained on the same demonstrations: per cell, the fingerprints the runs that
    trained on it record (``provenance.demos``); empty when no run records any."""
    recorded = [r for r in runs if r.demos]
    if not recorded:
        return ""
    seen: dict[str, set[str]] = {}
    for r in recorded:
        for cell, fp in r.demos.items():
            seen.setdefault(cell, set()).add(fp)
    differ = sorted(c for c, fps in seen.items() if len(fps) > 1)
    unrecorded = sorted({r.method for r in runs if not r.demos})
    tail = f"; the runs of {', '.join(unrecorded)} record none" if unrecorded else ""
    if differ:
        which = "; ".join(f"{c}: {_fingerprint_users(recorded, c)}" for c in differ)
        return (
            f"Demonstrations differ between the pooled runs in {len(differ)} cell(s) ({', '.join(differ)}): "
            f"they trained on different collections (provenance.demos){tail}. {which}."
        )
    return f"Demonstrations: the {len(recorded)} run(s) that record them trained on the same collection{tail}."


def _fingerprint_users(runs: Sequence[RunRecord], cell: str) -> str:
    """Each fingerprint of ``cell`` among ``runs`` with the split draws (in a root of one draw, the method and
    seed) whose runs trained on it: ``4da7f16c (s0), 59081fea (s1, s2)``."""
    users: dict[str, set[str]] = {}
    for r in runs:
        if cell in r.demos:
            users.setdefault(r.demos[cell], set()).add(r.draw or f"{r.method} seed {r.seed}")
    ordered = sorted(users.items(), key=lambda x: sorted(x[1]))
    return ", ".join(f"`{fp[:8]}` ({', '.join(sorted(keys))})" for fp, keys in ordered)


def ablation_table(protocol: str, ablation: Mapping[str, Any], blocks: Sequence[Block]) -> Table:
    groups = ablation["groups"]
    cols = ["Method", "Agent-Env Prototypes", "Policy Prototypes", "L_AEPD", *[f"{g} Avg" for g in groups]]
    cols += ["Avg over groups", "Paper Table 3 Avg"]
    rows = []
    for method, marks, paper in TABLE3_ROWS:
        row = ablation["rows"][method]
        rows.append(
            [
                method,
                *["✓" if x else "" for x in marks],
                *[format_estimate(row["per_group"].get(g)) for g in groups],
                format_estimate(row["overall"]),
                f"{paper:.2f}",
            ]
        )
    missing = [x | {"group": b.group} for b in blocks if b.group in groups for x in b.missing]
    missing = [x for x in missing if x["method"] in (*ABLATIONS, "modp")]
    notes = [
        "Ours: success_once averaged over the held-out cells of each group, then over the groups listed; "
        "seed-bootstrap 95% intervals. Paper Table 3 Avg: as printed (the paper does not say over which cells "
        "it averages), not comparable one to one.",
    ]
    if missing:
        notes.append(f"Missing runs, {len(missing)}:")
        notes += [f"`{x['command']}`" for x in missing]
    return Table(f"Ablation (Table 3 style) — protocol {protocol}", cols, rows, notes)


def paper_tables() -> list[Table]:
    out = []
    for g, (cells, rows) in PAPER_TABLE2.items():
        out.append(
            Table(
                f"Paper Table 2 — {GROUP_TITLES[g]} (the paper's held-out cells, in its order)",
                ["Method", *cells, "Avg"],
                [[{"hpt": "HPT", "modp": "MoDP"}[m], *[f"{v:.2f}" for v in vals]] for m, vals in rows.items()],
            )
        )
    return out


def _fmt_s(seconds: float) -> str:
    s = int(round(seconds))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


def sweep_lines(lb: Leaderboard, protocol: str, blocks: Sequence[Block]) -> list[str]:
    lines = []
    sweeps = lb.sweeps.get(protocol, [])
    if sweeps:
        total = sum(float(s["wall_s"]) for s in sweeps)
        ran = sum(1 for s in sweeps for j in s.get("jobs", []) if j.get("status") in ("done", "failed"))
        lines.append(
            f"Sweep wall time: {_fmt_s(total)} (h:mm:ss) over {len(sweeps)} `modp-bench sweep` invocation(s) "
            f"that ran {ran} run(s), from {', '.join(map(str, lb.sweep_files.get(protocol, [])))}; "
            f"last: `{sweeps[-1].get('command', '?')}` at {sweeps[-1].get('started', '?')}."
        )
    compute = sum(r.timing.get("train_s", 0.0) + r.timing.get("eval_s", 0.0) for b in blocks for r in b.runs)
    if compute:
        lines.append(f"Sum of train + eval time of the runs in these tables: {_fmt_s(compute)} (h:mm:ss).")
    return lines


def _protocol_header(protocol: str, info: Mapping[str, Any]) -> str:
    cohort = info["cohort"]
    if cohort is None:
        return f"Protocol `{protocol}` — no complete runs yet"
    gh, code, profile = cohort
    try:
        from ..grid.config import load_grid

        current = load_grid().hash()
        note = " (the packaged grid)" if gh == current else f" (the packaged grid hashes to {current})"
    except BenchError:
        note = ""
    return f"Protocol `{protocol}` — grid {gh}{note}, code {code}, profile {profile}"


STATS_TEXT = (
    f"Each figure: success rate (success_once: success at any step) pooled over seeds, with a "
    f"{CONFIDENCE:.0%} interval — Wilson score interval per cell over all episodes of all seeds; for Avg "
    f"(mean over the held-out cells) a seed-bootstrap percentile interval ({BOOTSTRAP_RESAMPLES} resamples of "
    f"the seeds with replacement, numpy default_rng({BOOTSTRAP_SEED})). n/cell: episodes per cell pooled over "
    "seeds. success_at_end is in leaderboard.csv / leaderboard.json. See docs/report.md."
)


def _nmi_text(diag: Mapping[str, Any] | None, key: str) -> str:
    p = (diag or {}).get(key) or {}
    return nmi_text(p.get("nmi"), p.get("nmi_chance"))


def mechanism_table(protocol: str, blocks: Sequence[Block]) -> Table | None:
    """MoDP's mechanism check per run: success on the evaluation cells under the learned routing, uniform routing
    over all pairs and another training cell's routing (Wilson 95% intervals), whether the routing acts, and the
    prototypes' agent / env NMI on the training cells beside its chance level (docs/method.md)."""
    keyed, acts = [], []
    order = group_order({b.group for b in blocks})
    for b in blocks:
        for r in b.runs:
            m = r.mechanism
            if not m:
                continue
            diag = m.get("diagnostics_train")
            acts.append(m.get("routing_acts") is True)
            keyed.append(
                (
                    (order.index(b.group), r.method, r.draw, r.seed),
                    [
                        GROUP_TITLES.get(b.group, b.group),
                        r.method,
                        f"{r.draw} / {r.seed}" if r.draw else str(r.seed),
                        routing_text(m.get("learned")),
                        routing_text(m.get("uniform")),
                        routing_text(m.get("wrong_pair")),
                        routing_verdict(m.get("routing_acts")),
                        _nmi_text(diag, "agent_purity"),
                        _nmi_text(diag, "env_purity"),
                    ],
                )
            )
    rows = [row for _, row in sorted(keyed, key=lambda kr: kr[0])]
    if not rows:
        return None
    layered = any(r.draw for b in blocks for r in b.runs)
    cols = ["Group", "Method", "draw / seed" if layered else "seed", "learned", "uniform", "wrong pair", "routing"]
    cols += ["agent NMI", "env NMI"]
    notes = [
        "Success_once on the evaluation cells under each routing (Wilson 95% interval). The routing does nothing "
        "when the learned and uniform intervals overlap. NMI of the prototype assignment on the training cells' "
        "validation inputs, with its chance level (labels permuted) in brackets.",
        f"The learned routing acts in {sum(acts)} of these {len(acts)} runs.",
    ]
    return Table(f"MoDP's mechanism check — protocol {protocol}", cols, rows, notes, left=3)


def _est_n(est: Estimate, n: int) -> str:
    return f"{format_estimate(est)} ({n})"


def draw_tables(protocol: str, pooled: Mapping[str, Any], runs: Sequence[RunRecord]) -> list[Table | str]:
    """The runs pooled over split draws: each method's mean held-out average per group over its (draw, seed)
    runs, the paired differences of :data:`leaderboard.PAIRED` over the runs both methods made (with the signs of
    the pairs), and whether ``runs`` (the pooled ones) trained on the same demonstrations."""
    groups = list(pooled["groups"])
    draws = ", ".join(f"`{d}`" for d in pooled["draws"])
    items: list[Table | str] = [
        f"Split draws pooled: {draws}. Each figure: the mean over (draw, training seed) runs of a run's average "
        "over its held-out cells, with a 95% interval from resampling those runs (n runs in brackets)."
    ]
    by_group = {g: [d for d, gs in pooled["draws"].items() if g in gs] for g in groups}
    if any(len(ds) != len(pooled["draws"]) for ds in by_group.values()):
        items[0] += (
            " Draws per group: "
            + "; ".join(f"{GROUP_TITLES.get(g, g)} {', '.join(f'`{d}`' for d in ds)}" for g, ds in by_group.items())
            + "."
        )
    methods = method_order({m for g in groups for m in pooled["groups"][g]})
    rows = [
        [
            _method_label(m),
            *[_est_n(x["estimate"], len(x["runs"])) if (x := pooled["groups"][g].get(m)) else MISSING for g in groups],
        ]  # fmt: skip
        for m in methods
    ]
    cols = ["Method", *[GROUP_TITLES.get(g, g) for g in groups]]
    items.append(Table(f"Pooled over split draws — protocol {protocol}", cols, rows))
    if pooled["paired"]:
        note = "Paired over the (draw, seed) runs both methods made; n pairs in brackets."
        items.append(paired_table(f"Paired differences over split draws — protocol {protocol}", pooled["paired"], note))
    if demos := demos_note(runs):
        items.append(f"{demos.removesuffix('.')} (all draws together).")
    return items


def paired_table(title: str, paired: Mapping[str, Mapping[str, Any]], note: str) -> Table:
    """The paired differences of :data:`leaderboard.PAIRED` (``leaderboard.pool_draws``), per group: the mean
    difference with its run-bootstrap interval, the signs of the pairs and what they resolve."""
    groups = group_order({g for per in paired.values() for g in per})
    rows = []
    for name, per_group in paired.items():
        cells = [_est_n(x["estimate"], len(x["pairs"])) if (x := per_group.get(g)) else MISSING for g in groups]
        rows.append([name.replace(" - ", " − "), *cells])
    notes = [note]
    for name, per_group in paired.items():
        first = name.split(" - ")[0]
        signs = ", ".join(
            f"{GROUP_TITLES.get(g, g)} {x['ahead']} / {x['behind']} / {len(x['pairs']) - x['ahead'] - x['behind']}"
            for g, x in per_group.items()
        )
        notes.append(f"{name.replace(' - ', ' − ')}: pairs where {first} is ahead / behind / level: {signs}.")
    notes.extend(_resolution_notes(paired))
    return Table(title, ["Difference", *[GROUP_TITLES.get(g, g) for g in groups]], rows, notes)


def _resolution_notes(paired: Mapping[str, Mapping[str, Any]]) -> list[str]:
    """What each paired difference can resolve (``stats.paired_resolution``), and the pairs the paper's margin
    needs where the paper has one."""
    lines = []
    for name, per_group in paired.items():
        res = {g: x["resolution"] for g, x in per_group.items() if x.get("resolution")}
        if not res:
            continue
        t_int = ", ".join(f"{GROUP_TITLES.get(g, g)} [{r['t_low']:.2f}, {r['t_high']:.2f}]" for g, r in res.items())
        detects = ", ".join(f"{GROUP_TITLES.get(g, g)} {r['detectable']:.2f}" for g, r in res.items())
        line = f"{name.replace(' - ', ' − ')}: paired t interval {t_int}; detects {detects}"
        margins = [
            f"{GROUP_TITLES.get(g, g)} {r['margin']:+.2f} needs "
            + (f"{r['pairs_needed']} pairs" if r["pairs_needed"] else f"more than {MAX_PAIRS} pairs")
            for g, r in res.items()
            if "margin" in r
        ]
        lines.append(line + (f"; the paper's Table-2 margin: {', '.join(margins)}." if margins else "."))
    if lines:
        lines.insert(
            0,
            f"Resolution: the {CONFIDENCE:.0%} paired t interval, and the smallest true difference a two-sided "
            f"paired t-test at {1 - CONFIDENCE:.0%} detects with {POWER:.0%} power given the spread of the pairs "
            '(docs/report.md, "Split draws").',
        )
    return lines


#: Beyond this many missing runs in one draw, the draw gets its sweep command instead of a command per run.
MISSING_PER_DRAW = 6


def draw_missing_lines(protocol: str, missing: Sequence[Mapping[str, Any]], runs_root: Path) -> list[str]:
    """The (draw, seed) runs a root of split draws lacks (``leaderboard.missing_over_draws``): a ``run`` command
    each, or one ``sweep`` command per draw that lacks many."""
    if not missing:
        return ["Every expected (draw, seed) run is complete."]
    lines = [f"Missing (draw, seed) runs, {len(missing)}:"]
    for draw in sorted({x["draw"] for x in missing}):
        mine = [x for x in missing if x["draw"] == draw]
        if len(mine) <= MISSING_PER_DRAW:
            lines += [f"`{x['command']}`" for x in mine]
            continue
        methods = ",".join(method_order({x["method"] for x in mine}))
        groups = ",".join(group_order({x["group"] for x in mine}))
        seeds = ",".join(str(s) for s in sorted({x["seed"] for x in mine}))
        lines.append(
            f"`{draw}`: {len(mine)} runs; `modp-bench sweep --protocol {protocol}{draw_splits_option(protocol, draw)}"
            f" --groups {groups} "
            f"--methods {methods} --seeds {seeds} --out {runs_root / draw}` makes them"
        )
    return lines


def room_blocks(lb: Leaderboard, protocol: str) -> list[Block]:
    """The blocks the headroom rule is read on: the protocol's main tables, and in a root of split draws every
    other draw's tables too (the blocks shown apart for their split hash alone)."""
    blocks = list(lb.protocols[protocol]["blocks"])
    if protocol in lb.draw_pooled:
        blocks += [b for b in lb.apart if b.protocol == protocol and b.differs == ["split hash"]]
    return blocks


def headroom_line(lb: Leaderboard, protocol: str) -> str:
    """The headroom rule read on :func:`room_blocks` (:func:`leaderboard.headroom`); empty without HPT runs."""
    room = headroom(room_blocks(lb, protocol))
    if room is None:
        return ""
    low, high = room["band"]
    per = ", ".join(f"{GROUP_TITLES.get(g, g)} {k}/{n}" for g, (k, n) in room["groups"].items())
    where = (
        "(draw, held-out cell) pairs of the per-draw tables below"
        if protocol in lb.draw_pooled
        else "held-out cells of the tables below"
    )
    return (
        f"Room to move (docs/interface.md, the headroom rule): HPT's pooled success_once lies in [{low:.2f}, "
        f"{high:.2f}] in {room['mid_cells']} of the {room['cells']} {where} ({per})."
    )


def render_sections(lb: Leaderboard) -> list[tuple[str, list[Table | str]]]:
    """(heading, [tables and text lines]) in document order; shared by the Markdown file and the terminal."""
    sections: list[tuple[str, list[Table | str]]] = []
    for protocol, info in lb.protocols.items():
        items: list[Table | str] = []
        if protocol in lb.draw_pooled:
            items += draw_tables(protocol, lb.draw_pooled[protocol], lb.draw_runs[protocol])
        if protocol in lb.draw_missing:
            items += draw_missing_lines(protocol, lb.draw_missing[protocol], lb.runs_root)
        if room := headroom_line(lb, protocol):
            items.append(room)
        for b in info["blocks"]:
            items.append(block_table(b, f"{GROUP_TITLES.get(b.group, b.group)} — protocol {protocol}"))
        if info["ablation"] is not None:
            items.append(ablation_table(protocol, info["ablation"], info["blocks"]))
        if protocol in lb.seed_paired:
            note = "Paired over the training seeds both methods ran in the tables above; n pairs in brackets."
            title = f"Paired differences over training seeds — protocol {protocol}"
            items.append(paired_table(title, lb.seed_paired[protocol], note))
        mech = mechanism_table(protocol, room_blocks(lb, protocol))
        if mech is not None:
            items.append(mech)
        items += sweep_lines(lb, protocol, info["blocks"])
        sections.append((_protocol_header(protocol, info), items))
    if lb.apart:
        items = [
            "These runs differ from the tables above in grid hash, split hash, code version or profile; they are "
            "never pooled with them. Each block holds runs that agree on all four."
        ]
        for b in lb.apart:
            title = (
                f"{GROUP_TITLES.get(b.group, b.group)} — protocol {b.protocol} — {b.label()} "
                f"(differs in: {', '.join(b.differs) or 'n/a'})"
            )
            items.append(block_table(b, title))
        sections.append(("Runs with different provenance (shown apart, not mixed)", items))
    if lb.incomplete:
        rows = [[x["path"], x["reason"], f"`{x['command']}`"] for x in lb.incomplete]
        items = [Table("Incomplete runs (not counted)", ["Run folder", "Why", "Resume / rerun"], rows, left=3)]
        sections.append(("Incomplete runs", items))
    paper_items: list[Table | str] = [NOT_COMPARABLE]
    paper_items.append(
        "Its held-out cells are the paper protocol's (`--protocol paper`), which differ from the canonical ones. "
        "Several figures (e.g. 0.51, 0.02, 0.52, 0.19) are not multiples of 1/30, so they are not single "
        "30-episode rates; the paper does not say how they were aggregated."
    )
    paper_items += paper_tables()
    sections.append(("The paper's Table 2 (reported, not comparable one to one)", paper_items))
    return sections


def markdown_text(lb: Leaderboard, prov: Mapping[str, Any]) -> str:
    from ..provenance import markdown_footer

    parts = ["# Leaderboard — grid suite (MoDP paper, Table 2 layout)\n", STATS_TEXT + "\n"]
    for heading, items in render_sections(lb):
        parts.append(f"## {heading}\n")
        for item in items:
            parts.append(table_markdown(item) if isinstance(item, Table) else item + "\n")
    return "\n".join(parts) + markdown_footer(dict(prov))


def print_terminal(lb: Leaderboard, console: Any = None) -> None:
    from rich.console import Console
    from rich.text import Text

    console = console or Console()
    console.print(Text(STATS_TEXT))
    for heading, items in render_sections(lb):
        console.rule(heading)
        for item in items:
            console.print(table_rich(item) if isinstance(item, Table) else Text(item))


CSV_FIELDS = (
    "source",
    "protocol",
    "group",
    "block",
    "method",
    "cell",
    "success_once",
    "success_once_low",
    "success_once_high",
    "success_at_end",
    "success_at_end_low",
    "success_at_end_high",
    "successes_once",
    "successes_at_end",
    "episodes",
    "seeds",
    "interval",
    "grid_hash",
    "split_hash",
    "code_version",
    "profile",
)


def _est_fields(prefix: str, est: Estimate | None) -> dict[str, Any]:
    if est is None:
        return {prefix: None, f"{prefix}_low": None, f"{prefix}_high": None}
    return {prefix: est.value, f"{prefix}_low": est.low, f"{prefix}_high": est.high}


def _result_records(b: Block, block_name: str) -> list[dict[str, Any]]:
    out = []
    base = {
        "source": "measured",
        "protocol": b.protocol,
        "group": b.group,
        "block": block_name,
        "grid_hash": b.grid_hash,
        "split_hash": b.split_hash,
        "code_version": b.code_version,
        "profile": b.profile,
    }
    for m in method_order(b.results):
        res = b.results[m]
        seeds = " ".join(str(s) for s in res.seeds)
        for c in b.cells:
            x = res.cells[c]
            out.append(
                base
                | {"method": m, "cell": c, "seeds": seeds, "interval": x["success_once"].method}
                | _est_fields("success_once", x["success_once"])
                | _est_fields("success_at_end", x["success_at_end"])
                | {k: x[k] for k in ("successes_once", "successes_at_end", "episodes")}
            )
        out.append(
            base
            | {"method": m, "cell": "Avg", "seeds": seeds, "interval": res.avg_once.method}
            | _est_fields("success_once", res.avg_once)
            | _est_fields("success_at_end", res.avg_at_end)
            | {"successes_once": None, "successes_at_end": None, "episodes": int(res.episodes.sum())}
        )
    return out


def csv_records(lb: Leaderboard) -> list[dict[str, Any]]:
    rows: list[dict[str, Any]] = []
    for protocol, info in lb.protocols.items():
        for b in info["blocks"]:
            rows += _result_records(b, "main")
        abl = info["ablation"]
        if abl is not None:
            for method, _, paper in TABLE3_ROWS:
                est = abl["rows"][method]["overall"]
                rows.append(
                    {
                        "source": "measured",
                        "protocol": protocol,
                        "group": "+".join(abl["groups"]),
                        "block": "ablation",
                        "method": method,
                        "cell": "Avg over groups",
                        "interval": est.method if est else None,
                    }
                    | _est_fields("success_once", est)
                )
                rows.append(
                    {"source": "paper-table3", "group": "unspecified", "method": method, "cell": "Avg"}
                    | {"success_once": paper}
                )
    for b in lb.apart:
        rows += _result_records(b, "apart")
    for g, (cells, per_method) in PAPER_TABLE2.items():
        for m, vals in per_method.items():
            for c, v in zip((*cells, "Avg"), vals, strict=True):
                rows.append({"source": "paper-table2", "protocol": "paper", "group": g, "method": m, "cell": c})
                rows[-1]["success_once"] = v
    return rows


def _result_json(res: MethodResult, cells: Sequence[str]) -> dict[str, Any]:
    return {
        "seeds": res.seeds,
        "cells": {
            c: {
                "episodes": res.cells[c]["episodes"],
                "successes_once": res.cells[c]["successes_once"],
                "successes_at_end": res.cells[c]["successes_at_end"],
                "success_once": res.cells[c]["success_once"].as_dict(),
                "success_at_end": res.cells[c]["success_at_end"].as_dict(),
            }
            for c in cells
        },
        "avg": {"success_once": res.avg_once.as_dict(), "success_at_end": res.avg_at_end.as_dict()},
    }


def _block_json(b: Block) -> dict[str, Any]:
    return {
        "protocol": b.protocol,
        "group": b.group,
        "grid_hash": b.grid_hash,
        "split_hash": b.split_hash,
        "code_version": b.code_version,
        "profile": b.profile,
        "cells": b.cells,
        "cells_source": b.cells_source,
        "methods": {m: _result_json(b.results[m], b.cells) for m in method_order(b.results)},
        "missing": b.missing,
        **({"differs_in": b.differs} if not b.main else {}),
    }


def _draws_json(pooled: Mapping[str, Any]) -> dict[str, Any]:
    return {
        "draws": pooled["draws"],
        "groups": {
            g: {m: {**x["estimate"].as_dict(), "runs": [list(k) for k in x["runs"]]} for m, x in per.items()}
            for g, per in pooled["groups"].items()
        },
        "paired": _paired_json(pooled["paired"]),
    }


def _paired_json(paired: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
    return {
        name: {
            g: {
                **x["estimate"].as_dict(),
                "pairs": [list(k) for k in x["pairs"]],
                "ahead": x["ahead"],
                "behind": x["behind"],
                "differences": x["differences"],
                "resolution": x["resolution"],
            }
            for g, x in per.items()
        }
        for name, per in paired.items()
    }


def json_payload(lb: Leaderboard) -> dict[str, Any]:
    protocols = {}
    for protocol, info in lb.protocols.items():
        abl = info["ablation"]
        protocols[protocol] = {
            "cohort": dict(zip(("grid_hash", "code_version", "profile"), info["cohort"], strict=True))
            if info["cohort"]
            else None,
            "groups": {b.group: _block_json(b) for b in info["blocks"]},
            "ablation": None
            if abl is None
            else {
                "groups": abl["groups"],
                "rows": {
                    m: {
                        "per_group": {g: e.as_dict() for g, e in abl["rows"][m]["per_group"].items()},
                        "overall": abl["rows"][m]["overall"].as_dict() if abl["rows"][m]["overall"] else None,
                        "paper_table3_avg": paper,
                    }
                    for m, _, paper in TABLE3_ROWS
                },
            },
            "sweeps": [
                {k: s.get(k) for k in ("started", "wall_s", "command", "backend", "workers")}
                for s in lb.sweeps.get(protocol, [])
            ],
        }
        protocols[protocol]["headroom"] = headroom(room_blocks(lb, protocol))
        if protocol in lb.draw_pooled:
            protocols[protocol]["draw_pooled"] = _draws_json(lb.draw_pooled[protocol])
        if protocol in lb.draw_missing:
            protocols[protocol]["draw_missing"] = lb.draw_missing[protocol]
        if protocol in lb.seed_paired:
            protocols[protocol]["seed_paired"] = _paired_json(lb.seed_paired[protocol])
    return {
        "suite": "grid",
        "statistics": {
            "cell": f"pooled over seeds, Wilson score interval {CONFIDENCE:.0%}",
            "avg": "mean over held-out cells of the pooled rates; seed-bootstrap percentile interval",
            "confidence": CONFIDENCE,
            "bootstrap_resamples": BOOTSTRAP_RESAMPLES,
            "bootstrap_rng_seed": BOOTSTRAP_SEED,
        },
        "protocols": protocols,
        "apart": [_block_json(b) for b in lb.apart],
        "incomplete": lb.incomplete,
        "paper": {
            "note": NOT_COMPARABLE,
            "table2": {
                g: {"cells": list(cells), "rows": {m: list(v) for m, v in rows.items()}}
                for g, (cells, rows) in PAPER_TABLE2.items()
            },
            "table3": {m: {"components": list(marks), "avg": paper} for m, marks, paper in TABLE3_ROWS},
        },
    }


def chart_files(lb: Leaderboard, out: Path, prov: Mapping[str, Any]) -> dict[Path, bytes]:
    """One PNG per group of every protocol: ``leaderboard_<group>.png`` for the first protocol (canonical when
    present), ``leaderboard_<protocol>_<group>.png`` for the others."""
    files = {}
    for i, (protocol, info) in enumerate(lb.protocols.items()):
        for b in info["blocks"]:
            cats = [*b.cells, "Avg"]
            series = {
                _method_label(m): [*(b.results[m].cells[c]["success_once"] for c in b.cells), b.results[m].avg_once]
                for m in method_order(b.results)
                if m not in ABLATIONS
            }
            name = f"leaderboard_{b.group}.png" if i == 0 else f"leaderboard_{protocol}_{b.group}.png"
            title = f"{GROUP_TITLES.get(b.group, b.group)} — protocol {protocol} (95% intervals)"
            files[out / name] = bar_chart_png(title, cats, series, prov)
    return files


def report_grid(
    runs: Path, out: Path, console: Any = None, command: str | None = None, splits_dir: Path = Path("splits")
) -> Leaderboard:
    """Build the grid leaderboard from ``runs`` and write leaderboard.{md,csv,json} and PNGs into ``out``.

    ``splits_dir`` only supplies the columns of groups that have no run yet."""
    from ..provenance import collect

    lb = build_leaderboard(runs, splits_dir)
    prov = collect(command)
    files: dict[Path, str | bytes] = {
        out / "leaderboard.md": markdown_text(lb, prov),
        out / "leaderboard.csv": csv_text(CSV_FIELDS, csv_records(lb), prov),
        out / "leaderboard.json": json_text(json_payload(lb), prov),
    }
    files.update(chart_files(lb, out, prov))
    write_files(files)
    print_terminal(lb, console)
    from rich.console import Console

    (console or Console()).print(f"wrote {', '.join(str(p) for p in files)}", markup=False)
    return lb
