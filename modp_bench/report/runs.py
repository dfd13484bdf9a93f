"""Run discovery: finished run folders read and validated (docs/architecture.md, "Run folders"), sweep records."""

from __future__ import annotations

import json
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import BenchError
from ..run_folder import EVAL_CELLS, FAILED, METRICS

DEFAULT_RUNS = Path("results/runs")
DEFAULT_OUT = Path("results")
_SEED_DIR = re.compile(r"seed(\d+)$")
#: Per suite, the folders above ``seed<k>`` in a runs folder; each is named after the metrics.json field it holds.
LAYOUTS = {"grid": ("protocol", "group", "method"), "metaworld": ("mode", "method")}


@dataclass
class RunRecord:
    """One run folder ``<root>/<protocol>/<group>/<method>/seed<k>/`` (MetaWorld: ``<root>/<mode>/<method>/seed<k>/``,
    protocol and group empty)."""

    path: Path
    protocol: str
    group: str
    method: str
    seed: int
    complete: bool
    reason: str = ""
    grid_hash: str = ""
    split_hash: str = ""
    code_version: str = ""
    profile: str = ""
    date: str = ""
    cells: dict[str, dict[str, int]] = field(default_factory=dict)
    timing: dict[str, float] = field(default_factory=dict)
    demos: dict[str, str] = field(default_factory=dict)  # cell -> demonstrations fingerprint (provenance.demos)
    mechanism: dict[str, Any] = field(default_factory=dict)  # metrics.json "mechanism" (MoDP's routing check)
    draw: str = ""  # the split draw's folder under a runs root that holds several (docs/report.md, "Split draws")
    suite: str = "grid"
    mode: str = ""  # MetaWorld: scratch | finetune
    unreadable: bool = False  # metrics.json is there but is not JSON (``reason`` says why)
    metrics: dict[str, Any] = field(default_factory=dict, repr=False)  # a finished run's whole metrics.json

    @property
    def metrics_path(self) -> Path:
        return self.path / METRICS

    @property
    def cohort(self) -> tuple[str, str, str]:
        return (self.grid_hash, self.code_version, self.profile)

    @property
    def block_key(self) -> tuple[str, str, str, str, str, str]:
        return (self.protocol, self.group, self.grid_hash, self.split_hash, self.code_version, self.profile)


def _field(d: Mapping[str, Any], key: str, typ: type | tuple[type, ...], file: Path, where: str = "") -> Any:
    name = f"{where}{key}"
    if key not in d:
        raise BenchError("missing required field", file, name)
    v = d[key]
    if isinstance(v, bool) and typ in (int, (int, float)):
        raise BenchError(f"expected a number, got {v!r}", file, name)
    if not isinstance(v, typ):
        raise BenchError(f"expected {getattr(typ, '__name__', typ)}, got {type(v).__name__}", file, name)
    return v


def load_run(path: Path, folder: Mapping[str, str | int], suite: str = "grid") -> RunRecord:
    """Read and validate one run folder; ``folder`` is what its path says (the :data:`LAYOUTS` fields and
    ``seed``). Unfinished runs come back with ``complete=False`` and a reason; a finished run whose metrics.json
    contradicts the schema or its folder raises a BenchError."""
    name = {k: str(v) for k, v in folder.items()}
    rec = RunRecord(path, name.get("protocol", ""), name.get("group", ""), name["method"], int(folder["seed"]), False)
    rec.suite, rec.mode = suite, name.get("mode", "")
    mpath = rec.metrics_path
    if not mpath.is_file():
        rec.reason = _failed_reason(path) or "no metrics.json (running, killed or failed; see run.log in the folder)"
        return rec
    try:
        m = json.loads(mpath.read_text(encoding="utf-8"))
    except UnicodeDecodeError as exc:
        raise BenchError(
            f"not UTF-8 text (byte {exc.start}: {exc.reason}); a foreign or damaged file?", mpath
        ) from None
    except (OSError, json.JSONDecodeError, RecursionError) as exc:
        rec.reason = f"metrics.json unreadable ({exc.__class__.__name__}: {exc})"
        rec.unreadable = True
        return rec
    if not isinstance(m, dict):
        raise BenchError("expected a JSON object", mpath)
    if m.get("complete") is not True:
        rec.reason = f"complete: {json.dumps(m.get('complete'))}"
        return rec
    found = m.get("suite", "grid")
    if found != suite:
        raise BenchError(f"a {found!r} run in a {suite} runs folder (use --suite {found})", mpath, "suite")
    for key, expected in folder.items():
        got = _field(m, key, int if key == "seed" else str, mpath)
        if got != expected:
            raise BenchError(f"{got!r} does not match the run folder ({expected!r})", mpath, key)
    if suite == "grid":  # pooled only within one grid and split (docs/report.md)
        rec.grid_hash = _field(m, "grid_hash", str, mpath)
        rec.split_hash = _field(m, "split_hash", str, mpath)
    rec.profile = str(m.get("profile", ""))
    prov = m.get("provenance") if isinstance(m.get("provenance"), dict) else {}
    rec.code_version = str(prov.get("commit", "unknown"))
    rec.date = str(prov.get("date", ""))
    demos = prov.get("demos", {})
    if not isinstance(demos, dict) or not all(isinstance(v, str) for v in demos.values()):
        raise BenchError("expected an object of cell -> fingerprint strings", mpath, "provenance.demos")
    rec.demos = {str(k): v for k, v in demos.items()}
    cells = _field(m, "cells", dict, mpath)
    if not cells:
        raise BenchError("no held-out cells", mpath, "cells")
    for key, c in cells.items():
        w = f"cells.{key}."
        if not isinstance(c, dict):
            raise BenchError("expected an object", mpath, f"cells.{key}")
        n = _field(c, "episodes", int, mpath, w)
        if n <= 0:
            raise BenchError("must be positive", mpath, f"{w}episodes")
        counts = {"episodes": n}
        for cnt, rate in (("successes_once", "success_once"), ("successes_at_end", "success_at_end")):
            k = _field(c, cnt, int, mpath, w)
            if not 0 <= k <= n:
                raise BenchError(f"{k} outside [0, {n}]", mpath, f"{w}{cnt}")
            if rate in c and abs(float(c[rate]) - k / n) > 1e-6:
                raise BenchError(f"{c[rate]} != {cnt}/episodes = {k}/{n}", mpath, f"{w}{rate}")
            counts[cnt] = k
        rec.cells[str(key)] = counts
    _check_episode_records(path, mpath, rec.cells)
    mech = m.get("mechanism")
    rec.mechanism = mech if isinstance(mech, dict) else {}
    timing = m.get("timing") if isinstance(m.get("timing"), dict) else {}
    rec.timing = {k: float(v) for k, v in timing.items() if isinstance(v, (int, float)) and not isinstance(v, bool)}
    rec.metrics = m
    rec.complete = True
    return rec


def _failed_reason(run_dir: Path) -> str | None:
    """The reason recorded in ``failed.json`` (training stopped on a non-finite loss), or None."""
    try:
        rec = json.loads((run_dir / FAILED).read_text(encoding="utf-8"))
    except (OSError, ValueError, RecursionError):
        return None
    if not isinstance(rec, dict):
        return None
    return f"failed at step {rec.get('step', '?')}: {rec.get('reason', 'see failed.json')} (see {FAILED})"


def _check_episode_records(path: Path, mpath: Path, cells: dict[str, dict[str, int]]) -> None:
    """A run's metrics.json agrees with its own per-cell evaluation records (``eval_cells.json``, where the run
    folder has one): a metrics.json edited by hand, or copied from another run, is refused in one line."""
    records = path / EVAL_CELLS
    if not records.is_file():
        return
    try:
        done = json.loads(records.read_text(encoding="utf-8")).get("cells") or {}
    except (OSError, ValueError, AttributeError):
        raise BenchError("unreadable or not a JSON object", records) from None
    for key, c in cells.items():
        got = done.get(key)
        if not isinstance(got, dict):
            continue  # a cell evaluated before records were kept
        for cnt in ("episodes", "successes_once", "successes_at_end"):
            if cnt in got and got[cnt] != c[cnt]:
                raise BenchError(
                    f"{c[cnt]} in metrics.json but {got[cnt]} in the run's own {EVAL_CELLS}; a metrics.json edited "
                    "or copied from another run?",
                    mpath,
                    f"cells.{key}.{cnt}",
                )


def draw_folders(root: Path) -> dict[str, Path]:
    """The split draws of a grid runs root: ``{"": root}`` when it holds protocol folders itself, else each
    sub-folder that does, by name (``<root>/<draw>/<protocol>/<group>/<method>/seed<k>``)."""
    from ..splits import PROTOCOLS

    if any((root / p).is_dir() for p in PROTOCOLS):
        return {"": root}
    return {d.name: d for d in sorted(root.iterdir()) if d.is_dir() and any((d / p).is_dir() for p in PROTOCOLS)}


def discover_runs(root: Path, suite: str = "grid") -> list[RunRecord]:
    """Every run folder under ``root`` in the suite's layout (grid: ``<protocol>/<group>/<method>/seed<k>``, or
    one such tree per split draw, :func:`draw_folders`; :data:`LAYOUTS`), sorted."""
    if suite == "grid" and root.is_dir():
        draws = draw_folders(root)
        if list(draws) != [""]:
            out = []
            for name, folder in draws.items():
                for rec in _discover(folder, suite):
                    rec.draw = name
                    out.append(rec)
            return out
    return _discover(root, suite)


def _discover(root: Path, suite: str) -> list[RunRecord]:
    levels = LAYOUTS[suite]
    out = []
    for path in sorted(root.glob("*/" * len(levels) + "seed*")):
        match = _SEED_DIR.fullmatch(path.name)
        if not path.is_dir() or not match:
            continue
        names = [p.name for p in reversed(path.parents[: len(levels)])]
        out.append(load_run(path, {**dict(zip(levels, names, strict=True)), "seed": int(match.group(1))}, suite))
    return out


def read_sweeps(root: Path, protocol: str) -> list[dict]:
    """The sweep records ``modp-bench sweep`` appends to ``<root>/<protocol>/sweeps.jsonl``."""
    path = root / protocol / "sweeps.jsonl"
    if not path.is_file():
        return []
    out = []
    for line in path.read_text(encoding="utf-8", errors="replace").splitlines():  # a damaged line is skipped
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            continue  # a sweep killed while appending leaves a partial last line
        if isinstance(rec, dict) and isinstance(rec.get("wall_s"), (int, float)):
            out.append(rec)
    return out
