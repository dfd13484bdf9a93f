"""Aggregation: runs pooled per (protocol, group, method) into blocks with intervals (docs/report.md)."""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import BenchError
from ..seeds import DEFAULT_RUN_SEEDS
from ..splits import PROTOCOLS
from ..stats import (
    Estimate,
    paired_resolution,
    pooled_rate,
    run_bootstrap_mean,
    seed_bootstrap_mean,
)
from .paper import ABLATIONS, GROUP_ORDER, PAPER_TABLE2, PRIMARY_METHODS, REFERENCE_METHODS, TABLE3_ROWS
from .runs import DEFAULT_RUNS, RunRecord, discover_runs, draw_folders, read_sweeps


@dataclass
class MethodResult:
    """A method pooled over the seeds of one block."""

    method: str
    seeds: list[int]
    cells: dict[str, dict[str, Any]]  # cell -> counts and Estimates
    avg_once: Estimate
    avg_at_end: Estimate
    once: np.ndarray  # [seeds, cells] successes_once
    at_end: np.ndarray  # [seeds, cells] successes_at_end
    episodes: np.ndarray  # [seeds, cells]


@dataclass
class Block:
    """Runs of one group that may be pooled: same protocol, grid hash, split hash, code version and profile."""

    protocol: str
    group: str
    grid_hash: str
    split_hash: str
    code_version: str
    profile: str
    cells: list[str]
    runs: list[RunRecord]
    main: bool
    cells_source: str = "runs"
    results: dict[str, MethodResult] = field(default_factory=dict)
    missing: list[dict[str, Any]] = field(default_factory=list)
    differs: list[str] = field(default_factory=list)
    #: methods shown as rows although the block has no run of them (a root of split draws: its missing runs)
    expected_methods: set[str] = field(default_factory=set)

    def label(self) -> str:
        return (
            f"grid {self.grid_hash or '?'}, split {self.split_hash or '?'}, code {self.code_version or '?'}, "
            f"profile {self.profile or '?'}"
        )


def method_order(methods: Iterable[str]) -> list[str]:
    """hpt, modp, other methods (alphabetical), ablations (Table 3 order), expert, oracle."""
    methods = set(methods)
    first = [m for m in PRIMARY_METHODS if m in methods]
    abl = [m for m in ABLATIONS if m in methods]
    ref = [m for m in REFERENCE_METHODS if m in methods]
    rest = sorted(methods - set(first) - set(abl) - set(ref))
    return first + rest + abl + ref


def group_order(groups: Iterable[str]) -> list[str]:
    groups = set(groups)
    return [g for g in GROUP_ORDER if g in groups] + sorted(groups - set(GROUP_ORDER))


def protocol_order(protocols: Iterable[str]) -> list[str]:
    protocols = set(protocols)
    known = [p for p in PROTOCOLS if p in protocols]
    return known + sorted(protocols - set(known))


def pool_method(method: str, runs: Sequence[RunRecord], cells: Sequence[str]) -> MethodResult:
    """Pool one method's runs (one per seed) over seeds: Wilson per cell, seed bootstrap for the Avg."""
    runs = sorted(runs, key=lambda r: r.seed)
    once = np.array([[r.cells[c]["successes_once"] for c in cells] for r in runs], dtype=np.int64)
    at_end = np.array([[r.cells[c]["successes_at_end"] for c in cells] for r in runs], dtype=np.int64)
    eps = np.array([[r.cells[c]["episodes"] for c in cells] for r in runs], dtype=np.int64)
    per_cell: dict[str, dict[str, Any]] = {}
    for j, c in enumerate(cells):
        n, k1, k2 = int(eps[:, j].sum()), int(once[:, j].sum()), int(at_end[:, j].sum())
        per_cell[c] = {
            "episodes": n,
            "successes_once": k1,
            "successes_at_end": k2,
            "success_once": pooled_rate(k1, n),
            "success_at_end": pooled_rate(k2, n),
        }
    return MethodResult(
        method=method,
        seeds=[r.seed for r in runs],
        cells=per_cell,
        avg_once=seed_bootstrap_mean(once, eps),
        avg_at_end=seed_bootstrap_mean(at_end, eps),
        once=once,
        at_end=at_end,
        episodes=eps,
    )


#: The headroom rule's band (docs/interface.md, "The informative setting: a headroom rule"): a held-out cell where
#: HPT succeeds in between these leaves room for a better method to show and a worse one to fall.
HEADROOM_BAND = (0.15, 0.85)


def headroom(blocks: Sequence[Block], method: str = "hpt") -> dict[str, Any] | None:
    """How many held-out cells of ``blocks`` (the main tables; in a root of split draws, every draw's) have
    ``method``'s pooled success_once inside :data:`HEADROOM_BAND`, in all and per group; None when ``method``
    has no run in them. A cell of two blocks (two draws) counts once per block."""
    low, high = HEADROOM_BAND
    groups: dict[str, list[int]] = {}
    for b in blocks:
        res = b.results.get(method)
        if res is None:
            continue
        rates = [c["successes_once"] / c["episodes"] for c in res.cells.values() if c["episodes"]]
        counts = groups.setdefault(b.group, [0, 0])
        counts[0] += sum(low <= x <= high for x in rates)
        counts[1] += len(rates)
    if not groups:
        return None
    mid, cells = (sum(v[i] for v in groups.values()) for i in (0, 1))
    return {"method": method, "band": [low, high], "mid_cells": mid, "cells": cells, "groups": groups}


def _split_file_cells(protocol: str, group: str, splits_dir: Path) -> list[str]:
    """Held-out cells from the committed split file, for a group without any run (columns of empty rows)."""
    import yaml

    path = splits_dir / protocol / f"{group}.yaml"
    try:
        raw = yaml.safe_load(path.read_text())
        return [f"{a}:{e}" for a, e in raw["test"]]
    except (OSError, yaml.YAMLError, KeyError, TypeError, ValueError, RecursionError):
        return []


def _latest(runs: Iterable[RunRecord]) -> str:
    return max((r.date for r in runs), default="")


def _pick(counter_runs: Mapping[Any, list[RunRecord]]) -> Any:
    """The key with the most runs; ties go to the key whose newest run is newest."""
    return max(counter_runs, key=lambda k: (len(counter_runs[k]), _latest(counter_runs[k]), str(k)))


def draw_splits_option(protocol: str, draw: str) -> str:
    """`` --splits splits/draws/<draw>``, the split files of a draw folder as scripts/board_sweep.sh makes them;
    empty for no draw and for the paper protocol (its lists are fixed: one splits/ folder for every draw)."""
    return f" --splits {_draw_splits_dir(protocol, draw, Path('splits'))}" if draw and protocol != "paper" else ""


def _draw_splits_dir(protocol: str, draw: str, splits_dir: Path) -> Path:
    """The split folder of a draw (:func:`draw_splits_option`); ``splits_dir`` for no draw and the paper protocol."""
    return splits_dir / "draws" / draw if draw and protocol != "paper" else splits_dir


def _run_command(
    method: str, group: str, protocol: str, seed: int, block: Block | None, runs_root: Path, draw: str = ""
) -> str:
    """The ``run`` command that makes (or resumes) a run; ``draw``: the split draw folder it belongs to."""
    cmd = f"modp-bench run --method {method} --group {group} --protocol {protocol} --seed {seed}"
    cmd += draw_splits_option(protocol, draw)
    if block is not None and block.profile and block.profile != "quick":
        cmd += f" --profile {block.profile}"
    if block is not None and block.runs:
        eps = Counter(n["episodes"] for r in block.runs for n in r.cells.values()).most_common(1)[0][0]
        if eps != 30:
            cmd += f" --episodes {eps}"
    if runs_root != DEFAULT_RUNS:
        cmd += f" --out {runs_root}"
    return cmd


def _block_cells(runs: Sequence[RunRecord]) -> list[str]:
    """The held-out cells of a block, in the order of the first run; every run must have the same set."""
    ref = sorted(runs, key=lambda r: (r.method, r.seed))[0]
    cells = list(ref.cells)
    for r in runs:
        if set(r.cells) != set(cells):
            raise BenchError(
                f"held-out cells {sorted(r.cells)} differ from {sorted(cells)} of {ref.metrics_path} "
                f"although both record split {r.split_hash}",
                r.metrics_path,
                "cells",
            )
    return cells


@dataclass
class Leaderboard:
    """Everything the report writes, computed before anything is written."""

    runs_root: Path
    protocols: dict[str, dict[str, Any]]  # protocol -> {"cohort": ..., "blocks": [Block], "ablation": ...}
    apart: list[Block]
    incomplete: list[dict[str, Any]]
    sweeps: dict[str, list[dict]]
    #: protocol -> the runs pooled over split draws (:func:`pool_draws`), where the runs root holds several draws
    draw_pooled: dict[str, dict[str, Any]] = field(default_factory=dict)
    #: protocol -> the (draw, seed) runs missing from a runs root of split draws (:func:`missing_over_draws`)
    draw_missing: dict[str, list[dict[str, Any]]] = field(default_factory=dict)
    #: protocol -> the complete runs that ``draw_pooled`` pooled
    draw_runs: dict[str, list[RunRecord]] = field(default_factory=dict)
    #: protocol -> the ``sweeps.jsonl`` files ``sweeps`` was read from (one per split draw in a root of draws)
    sweep_files: dict[str, list[Path]] = field(default_factory=dict)
    #: protocol -> the paired differences over training seeds of its main tables (one split draw; ``pool_draws``)
    seed_paired: dict[str, dict[str, Any]] = field(default_factory=dict)


#: Two run averages closer than this are level (the same rates summed in another order).
LEVEL = 1e-9

#: The paired differences the draw-pooled view reports: (method, baseline).
PAIRED = (
    ("modp", "hpt"),
    ("modp", "hpt-equal-steps"),
    *(("modp", ablation) for ablation in ABLATIONS),  # Table 3 on the grid: what each component adds, per draw
)


def paper_margin(method: str, base: str, group: str) -> float | None:
    """The paper's Table-2 Avg. difference ``method`` − ``base`` in ``group``, where the paper reports both."""
    if group not in PAPER_TABLE2:
        return None
    avg = {m: row[-1] for m, row in PAPER_TABLE2[group][1].items()}
    return round(avg[method] - avg[base], 2) if method in avg and base in avg else None


def _run_avg(r: RunRecord) -> float:
    """A run's average success_once over its held-out cells."""
    return float(np.mean([c["successes_once"] / c["episodes"] for c in r.cells.values()]))


def _run_avgs(runs: Iterable[RunRecord]) -> dict[str, dict[tuple[str, int], float]]:
    """method -> (draw, seed) -> the run's held-out average (:func:`_run_avg`)."""
    out: dict[str, dict[tuple[str, int], float]] = {}
    for r in runs:
        out.setdefault(r.method, {})[(r.draw, r.seed)] = _run_avg(r)
    return out


def paired_differences(
    group: str, by_method: Mapping[str, Mapping[tuple[str, int], float]]
) -> dict[str, dict[str, Any]]:
    """Of one group, keyed ``"<method> - <base>"`` for each pair of :data:`PAIRED` that both ran: the run averages'
    differences over the (draw, seed) runs both made, their run-bootstrap mean, signs and resolution."""
    out: dict[str, dict[str, Any]] = {}
    for m, base in PAIRED:
        if m in by_method and base in by_method:
            keys = sorted(set(by_method[m]) & set(by_method[base]))
            if keys:
                diffs = [by_method[m][k] - by_method[base][k] for k in keys]
                out[f"{m} - {base}"] = {
                    "estimate": run_bootstrap_mean(diffs),
                    "pairs": keys,
                    "differences": diffs,
                    "resolution": paired_resolution(diffs, paper_margin(m, base, group)),
                    # the sign of each pair's difference: does it hold on more than one draw?
                    "ahead": sum(d > LEVEL for d in diffs),
                    "behind": sum(d < -LEVEL for d in diffs),
                }
    return out


def paired_by_name(
    by_group: Mapping[str, Mapping[str, Mapping[tuple[str, int], float]]],
) -> dict[str, dict[str, dict[str, Any]]]:
    """:func:`paired_differences` of each group (group -> :func:`_run_avgs`), keyed name -> group."""
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for g, by_method in by_group.items():
        for name, per in paired_differences(g, by_method).items():
            out.setdefault(name, {})[g] = per
    return out


def pool_draws(runs: Sequence[RunRecord]) -> dict[str, Any]:
    """Complete runs of one protocol from several split draws, pooled per group and method: the mean over the
    (draw, training seed) runs of each run's held-out average with a run-bootstrap interval, and the paired
    differences of :data:`PAIRED` over the (draw, seed) pairs both methods ran, with what they can resolve against
    the paper's margin (``stats.paired_resolution``; docs/report.md, "Split draws")."""
    groups = group_order({r.group for r in runs})
    out: dict[str, Any] = {"draws": {}, "groups": {}, "paired": {}}
    for r in runs:
        out["draws"].setdefault(r.draw, {})[r.group] = r.split_hash
    by_group = {g: _run_avgs([r for r in runs if r.group == g]) for g in groups}
    for g, by_method in by_group.items():
        out["groups"][g] = {
            m: {"estimate": run_bootstrap_mean(list(v.values())), "runs": sorted(v)}
            for m, v in ((m, by_method[m]) for m in method_order(by_method))
        }
    out["paired"] = paired_by_name(by_group)
    return out


def missing_over_draws(
    protocol: str,
    protocol_runs: Sequence[RunRecord],
    groups: Sequence[str],
    runs_root: Path,
    swept: Mapping[str, set[str]] | None = None,
) -> list[dict]:
    """The runs a root of split draws lacks: every (draw, training seed) pair that HPT or MoDP ran in some group is
    expected of every method that ran anywhere in the root, in each group of its draw (an ablation only in the
    groups where it ran), as scripts/board_sweep.sh makes them. A draw's groups are those its sweep records
    (``swept``: draw -> the groups of its ``sweeps.jsonl`` jobs) and HPT or MoDP ran in; every group for a draw
    without a record. Each with the ``run`` command that makes it."""
    swept = swept or {}
    done = {(r.group, r.method, r.draw, r.seed) for r in protocol_runs if r.complete}
    ran_in = {(r.group, r.method) for r in protocol_runs}
    keys_of: dict[str, set[tuple[str, int]]] = {}
    for r in protocol_runs:
        keys_of.setdefault(r.method, set()).add((r.draw, r.seed))
    primary = set().union(*(keys_of.get(m, set()) for m in PRIMARY_METHODS))
    groups_of = {d: set(gs) for d, gs in swept.items() if gs}
    for r in protocol_runs:
        if r.method in PRIMARY_METHODS and r.draw in groups_of:
            groups_of[r.draw].add(r.group)
    out = []
    for g in groups:
        for m in method_order(set(keys_of) | set(PRIMARY_METHODS)):
            if m in ABLATIONS and (g, m) not in ran_in:
                continue
            for draw, seed in sorted(primary):
                if draw in groups_of and g not in groups_of[draw]:
                    continue
                if (g, m, draw, seed) not in done:
                    cmd = _run_command(m, g, protocol, seed, None, runs_root / draw, draw)
                    out.append({"group": g, "method": m, "draw": draw, "seed": seed, "command": cmd})
    return out


def _swept_groups(records: Sequence[Mapping[str, Any]]) -> set[str]:
    """The groups the jobs of a draw's sweep records name (queued jobs included: a stopped sweep records them)."""
    return {
        j["group"]
        for rec in records
        for j in rec.get("jobs") or []
        if isinstance(j, Mapping) and isinstance(j.get("group"), str)
    }


def _expected(protocol_runs: Sequence[RunRecord], groups: Sequence[str]) -> dict[tuple[str, str], set[int]]:
    """(group, method) -> the seeds that should exist (see docs/report.md, "Missing runs")."""
    seeds_of: dict[str, set[int]] = {}
    for r in protocol_runs:
        seeds_of.setdefault(r.method, set()).add(r.seed)
    primary = set(DEFAULT_RUN_SEEDS).union(*(seeds_of.get(m, set()) for m in PRIMARY_METHODS))
    ablation_groups = {r.group for r in protocol_runs if r.method in ABLATIONS}
    out: dict[tuple[str, str], set[int]] = {}
    for g in groups:
        for m in PRIMARY_METHODS:
            out[(g, m)] = set(primary)
        for m, seeds in seeds_of.items():
            if m in PRIMARY_METHODS:
                continue
            if m in ABLATIONS and g not in ablation_groups:
                continue
            out[(g, m)] = set(seeds)
    return out


def build_leaderboard(runs_root: Path, splits_dir: Path = Path("splits")) -> Leaderboard:
    """Read every run under ``runs_root`` and aggregate it into blocks (docs/report.md)."""
    if not runs_root.is_dir():
        raise BenchError("no such folder (run `modp-bench sweep` or `modp-bench run` first)", runs_root, "--runs")
    records = discover_runs(runs_root)
    if not records:
        raise BenchError(
            "no run folders <protocol>/<group>/<method>/seed<k> found (run `modp-bench sweep` first)",
            runs_root,
            "--runs",
        )
    protocols: dict[str, dict[str, Any]] = {}
    apart: list[Block] = []
    incomplete: list[dict[str, Any]] = []
    draws = draw_folders(runs_root)
    layered = list(draws) != [""]  # one runs tree per split draw: missing runs are (draw, seed) pairs
    draw_missing: dict[str, list[dict[str, Any]]] = {}
    # protocol -> draw -> its sweep records, read once: the missing runs and the sweep summary both use them
    draw_sweeps = {
        p: {d: read_sweeps(folder, p) for d, folder in draws.items()}
        for p in protocol_order({r.protocol for r in records})
    }
    for protocol in draw_sweeps:
        prun = [r for r in records if r.protocol == protocol]
        done = [r for r in prun if r.complete]
        by_cohort: dict[tuple[str, str, str], list[RunRecord]] = {}
        for r in done:
            by_cohort.setdefault(r.cohort, []).append(r)
        cohort = _pick(by_cohort) if by_cohort else None
        groups = group_order(set(GROUP_ORDER) | {r.group for r in prun})
        # a root of draws expects (draw, seed) pairs, listed by missing_over_draws below, not seeds per block
        expected = _expected(prun, groups) if not layered else {}
        blocks: list[Block] = []
        for g in groups:
            gruns = [r for r in by_cohort.get(cohort, []) if r.group == g] if cohort else []
            by_split: dict[str, list[RunRecord]] = {}
            for r in gruns:
                by_split.setdefault(r.split_hash, []).append(r)
            split = _pick(by_split) if by_split else ""
            main_runs = by_split.get(split, [])
            if main_runs:
                cells, source = _block_cells(main_runs), "runs"
            else:  # in a root of draws, the first draw's split file that has the group
                cells, source = [], "none"
                for sdir in dict.fromkeys(_draw_splits_dir(protocol, d, splits_dir) for d in draws):
                    if cells := _split_file_cells(protocol, g, sdir):
                        source = str(sdir / protocol / f"{g}.yaml")
                        break
            grid_hash, code, profile = cohort if cohort else ("", "", "")
            block = Block(protocol, g, grid_hash, split, code, profile, cells, main_runs, True, source)
            by_method: dict[str, list[RunRecord]] = {}
            for r in main_runs:
                by_method.setdefault(r.method, []).append(r)
            for m, mruns in by_method.items():
                block.results[m] = pool_method(m, mruns, cells)
            for m in method_order({mm for (gg, mm) in expected if gg == g}):  # empty in a root of draws
                have = set(block.results[m].seeds) if m in block.results else set()
                for s in sorted(expected[(g, m)] - have):
                    block.missing.append(
                        {"method": m, "seed": s, "command": _run_command(m, g, protocol, s, block, runs_root)}
                    )
            blocks.append(block)
            for r in prun:
                if r.group == g and not r.complete:
                    incomplete.append(
                        {
                            "path": str(r.path),
                            "protocol": protocol,
                            "group": g,
                            "method": r.method,
                            "seed": r.seed,
                            "reason": r.reason,
                            "command": _run_command(r.method, g, protocol, r.seed, block, r.path.parents[3], r.draw),
                        }
                    )
            # every other complete run of this group is shown apart, one block per provenance key
            main_keys = {r.block_key for r in main_runs}
            others: dict[tuple, list[RunRecord]] = {}
            for r in done:
                if r.group == g and r.block_key not in main_keys:
                    others.setdefault(r.block_key, []).append(r)
            for key, oruns in sorted(others.items()):
                _, _, gh, sh, cv, pf = key
                ob = Block(protocol, g, gh, sh, cv, pf, _block_cells(oruns), oruns, False)
                ob.differs = [
                    name
                    for name, a, b in (
                        ("grid hash", gh, grid_hash),
                        ("split hash", sh, split),
                        ("code version", cv, code),
                        ("profile", pf, profile),
                    )
                    if a != b
                ]
                om: dict[str, list[RunRecord]] = {}
                for r in oruns:
                    om.setdefault(r.method, []).append(r)
                for m, mruns in om.items():
                    ob.results[m] = pool_method(m, mruns, ob.cells)
                apart.append(ob)
        if layered:
            swept = {d: _swept_groups(recs) for d, recs in draw_sweeps[protocol].items()}
            draw_missing[protocol] = missing_over_draws(protocol, prun, groups, runs_root, swept)
            for b in blocks:
                b.expected_methods = {x["method"] for x in draw_missing[protocol] if x["group"] == b.group}
        protocols[protocol] = {
            "cohort": cohort,
            "blocks": blocks,
            "ablation": _ablation(blocks),
        }
    sweeps = {p: [s for recs in draw_sweeps[p].values() for s in recs] for p in protocols}
    sweep_files = {p: [f for d in draws.values() if (f := d / p / "sweeps.jsonl").is_file()] for p in protocols}
    draw_pooled, draw_runs = {}, {}
    for protocol in protocols:
        done = [r for r in records if r.protocol == protocol and r.complete]
        if len({r.draw for r in done}) > 1:
            draw_pooled[protocol], draw_runs[protocol] = pool_draws(done), done
    # one split draw: the main tables' methods paired over their training seeds
    seed_paired = {
        p: paired
        for p, info in protocols.items()
        if p not in draw_pooled and (paired := paired_by_name({b.group: _run_avgs(b.runs) for b in info["blocks"]}))
    }
    return Leaderboard(
        runs_root, protocols, apart, incomplete, sweeps, draw_pooled, draw_missing, draw_runs, sweep_files, seed_paired
    )


def _ablation(blocks: Sequence[Block]) -> dict[str, Any] | None:
    """The Table-3 block: for each ablation method, its Avg per group and the mean over the ablated groups."""
    groups = [b for b in blocks if any(m in b.results for m in ABLATIONS)]
    if not groups:
        return None
    rows = {}
    for method, _, _ in TABLE3_ROWS:
        per_group = {b.group: b.results[method].avg_once for b in groups if method in b.results}
        overall = None
        if len(per_group) == len(groups):
            res = [b.results[method] for b in groups]
            overall = seed_bootstrap_mean([r.once for r in res], [r.episodes for r in res])
        rows[method] = {"per_group": per_group, "overall": overall}
    return {"groups": [b.group for b in groups], "rows": rows}
