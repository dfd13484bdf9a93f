"""Held-out splits of the agent x environment grid (MoDP paper, Definition 1 / Eq. 1, Table 2, Fig. 5).

Three protocols write one split file per evaluation group (``splits/<protocol>/<group>.yaml``):

* ``paper``: the five held-out combinations of each group exactly as printed in Table 2 (alpha_i -> a_i,
  epsilon_j -> e_j), in the table's order, oddities included; the inconsistencies are reported as warnings.
* ``canonical`` (default): the Fig. 5 blocks are derived from the grid's agent and env domains and each group
  holds out ``min(5, |block|)`` cells of its own block, drawn with a seed.
* ``block``: in-domain as ``canonical``; each cross group holds out its whole block, so no agent of the held-out
  agent domain ever trained on a task of the held-out env domain.

In every protocol the training set of a group is every other cell of the grid. The validator enforces
Definition 1 (Eq. 1): every test agent and every test env is seen in some training cell, and no test cell
is a training cell. See docs/splits.md for the reasoning behind every choice.

Public API (imported by run / train / report): :data:`GROUPS`, :data:`PROTOCOLS`, :func:`normalize_group`,
:func:`normalize_protocol`, :class:`Split` (with :meth:`Split.split_hash`), :func:`split_path`,
:func:`load_split`, :func:`group_blocks`, :func:`make_split`, :func:`make_splits_cmd`, :func:`check_splits_cmd`.
"""

from __future__ import annotations

import hashlib
import json
import os
import random
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from .errors import BenchError, check_out_dir, ensure_dir
from .grid.config import Grid, cell_key, load_grid, load_yaml

Cell = tuple[str, str]

GROUPS: tuple[str, ...] = ("in-domain", "cross-agent", "cross-env", "cross-domain")
PROTOCOLS: tuple[str, ...] = ("canonical", "paper", "block")
#: Protocols whose splits are drawn with a seed (the paper protocol has none).
SEEDED_PROTOCOLS: tuple[str, ...] = ("canonical", "block")
HELD_OUT_PER_GROUP = 5  # Table 2: "Each group contains 5 held-out combinations."

_GROUP_ALIASES = {
    "in-domain": "in-domain",
    "indomain": "in-domain",
    "cross-agent": "cross-agent",
    "cross-agent-domain": "cross-agent",
    "cross-env": "cross-env",
    "cross-env-domain": "cross-env",
    "cross-environment": "cross-env",
    "cross-environment-domain": "cross-env",
    "cross-domain": "cross-domain",
}

# Table 2 of the paper, verbatim and in the printed order (alpha_i -> a_i, epsilon_j -> e_j).
PAPER_TABLE2: dict[str, tuple[Cell, ...]] = {
    "in-domain": (("a2", "e1"), ("a3", "e3"), ("a2", "e2"), ("a3", "e1"), ("a1", "e1")),
    "cross-agent": (("a5", "e3"), ("a4", "e1"), ("a4", "e3"), ("a5", "e1"), ("a4", "e2")),
    "cross-env": (("a3", "e3"), ("a2", "e3"), ("a3", "e4"), ("a2", "e4"), ("a1", "e5")),
    "cross-domain": (("a3", "e3"), ("a3", "e5"), ("a4", "e5"), ("a4", "e3"), ("a5", "e4")),
}

_FIELDS: dict[str, str] = {
    "protocol": "string",
    "group": "string",
    "seed": "integer (canonical, block) or null (paper)",
    "grid_hash": "string",
    "test": "list of [agent, env]",
    "train": "list of [agent, env]",
}


def normalize_group(name: str) -> str:
    """Map a group name (short, long as in Table 2, any case, ``_`` or ``-``) to its short name.

    ``cross-agent-domain`` -> ``cross-agent``; ``Cross-Environment-Domain`` -> ``cross-env``.
    Unknown names raise :class:`BenchError` with field ``--group``.
    """
    key = "-".join(str(name).strip().lower().replace("_", "-").split())
    if key not in _GROUP_ALIASES:
        raise BenchError(
            f"unknown group {name!r} (known: {', '.join(GROUPS)}; long names such as cross-agent-domain, "
            "cross-env-domain, cross-environment-domain are accepted)",
            None,
            "--group",
        )
    return _GROUP_ALIASES[key]


def normalize_protocol(name: str) -> str:
    """``canonical``, ``paper`` or ``block`` (any case); anything else raises :class:`BenchError` (``--protocol``)."""
    key = str(name).strip().lower()
    if key not in PROTOCOLS:
        raise BenchError(f"unknown protocol {name!r} (known: {', '.join(PROTOCOLS)})", None, "--protocol")
    return key


def split_path(splits_dir: str | Path, protocol: str, group: str) -> Path:
    """Where the split file of ``protocol`` / ``group`` lives: ``<splits_dir>/<protocol>/<group>.yaml``."""
    return Path(splits_dir) / normalize_protocol(protocol) / f"{normalize_group(group)}.yaml"


@dataclass
class Split:
    """One held-out split: the training cells and the test cells of one group (Definition 1, Eq. 1).

    ``seed`` is the draw seed of the canonical protocol and ``None`` for the paper protocol (no draw).
    ``warnings`` lists the paper's inconsistencies (and any other non-fatal oddity) found when loading.
    """

    protocol: str
    group: str
    seed: int | None
    grid_hash: str
    train: list[Cell]
    test: list[Cell]
    warnings: list[str] = field(default_factory=list)
    source: str = ""

    def split_hash(self) -> str:
        """A short content hash of the split (order-independent), recorded in every run's metrics.json."""
        payload = {
            "protocol": self.protocol,
            "group": self.group,
            "seed": self.seed,
            "grid_hash": self.grid_hash,
            "train": sorted(self.train),
            "test": sorted(self.test),
        }
        return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:12]

    @property
    def train_agents(self) -> list[str]:
        return sorted({a for a, _ in self.train})

    @property
    def train_envs(self) -> list[str]:
        return sorted({e for _, e in self.train})


# ---------------------------------------------------------------------------------------------------------
# Fig. 5 blocks


def _home_domain(domain_of: dict[str, str]) -> str:
    # The reference ("home") domain is that of the smallest id, so the blocks depend only on grid content
    # (the grid hash), never on the order of the YAML.
    return domain_of[min(domain_of)]


def group_blocks(grid: Grid) -> dict[str, list[Cell]]:
    """The four Fig. 5 blocks of ``grid``, each a sorted list of cells.

    The home agent domain H_A is the domain of the smallest agent id (a1: Fetch), the home env domain H_E that
    of the smallest env id (e1: drawers). in-domain = H_A x H_E; cross-agent = other agents x H_E;
    cross-env = H_A x other envs; cross-domain = other agents x other envs. Blocks may be empty when the grid
    has a single agent or env domain.
    """
    a_dom = {a.id: a.domain for a in grid.agents.values()}
    e_dom = {e.id: e.domain for e in grid.envs.values()}
    ha, he = _home_domain(a_dom), _home_domain(e_dom)
    blocks: dict[str, list[Cell]] = {g: [] for g in GROUPS}
    for a, e in sorted(grid.cells):
        home_a, home_e = a_dom[a] == ha, e_dom[e] == he
        if home_a and home_e:
            blocks["in-domain"].append((a, e))
        elif home_e:
            blocks["cross-agent"].append((a, e))
        elif home_a:
            blocks["cross-env"].append((a, e))
        else:
            blocks["cross-domain"].append((a, e))
    return blocks


def block_of(grid: Grid, cell: Cell) -> str:
    """The group whose Fig. 5 block contains ``cell``."""
    for g, cells in group_blocks(grid).items():
        if cell in cells:
            return g
    raise BenchError(f"cell ({cell[0]},{cell[1]}) is not in the grid", grid.source, "cells")


def _describe_block(grid: Grid, group: str) -> str:
    cells = group_blocks(grid)[group]
    agents = sorted({a for a, _ in cells})
    envs = sorted({e for _, e in cells})
    return f"agents {','.join(agents)} x envs {','.join(envs)}"


# ---------------------------------------------------------------------------------------------------------
# Building splits


def _definition1_violation(train: Sequence[Cell], test: Sequence[Cell]) -> str | None:
    """The first way ``test`` breaks Eq. 1 given ``train``, or None."""
    tr = set(train)
    agents = {a for a, _ in train}
    envs = {e for _, e in train}
    for a, e in test:
        if (a, e) in tr:
            return f"cell ({a},{e}) is also a training cell"
        if a not in agents:
            return f"agent {a!r} of test cell ({a},{e}) is in no training cell"
        if e not in envs:
            return f"env {e!r} of test cell ({a},{e}) is in no training cell"
    return None


def _draw(block: list[Cell], k: int, rng: random.Random) -> list[Cell]:
    # Only Random.random() is guaranteed to produce the same stream on every Python version (sample() and
    # shuffle() are not), so order the block by one uniform key per cell and take the first k.
    keys = [rng.random() for _ in block]
    order = sorted(range(len(block)), key=lambda i: (keys[i], i))
    return sorted(block[i] for i in order[:k])


def _check_domains(grid: Grid, protocol: str) -> None:
    for which, domains in (("agent", grid.agent_domains()), ("env", grid.env_domains())):
        if len(domains) < 2:
            raise BenchError(
                f"the {protocol} protocol needs >= 2 {which} domains (Fig. 5 blocks), this grid has one: "
                f"{next(iter(domains))!r}",
                grid.source,
                f"{which}s.*.domain",
            )


def _canonical_test(grid: Grid, group: str, seed: int) -> list[Cell]:
    _check_domains(grid, "canonical")
    block = group_blocks(grid)[group]
    # One draw suffices: with >= 2 agent domains and >= 2 env domains every agent (env) of a block also has
    # cells outside it, and all of those are training cells, so Definition 1 cannot fail. make_split still
    # checks it and fails loudly rather than redrawing (docs/splits.md).
    return _draw(block, min(HELD_OUT_PER_GROUP, len(block)), random.Random(seed))


def _block_test(grid: Grid, group: str, seed: int) -> list[Cell]:
    # The whole cross block is held out: each of its agents is still seen on the home envs' other domain and each
    # of its envs with the home agents, so Definition 1 holds (docs/splits.md, protocol block).
    _check_domains(grid, "block")
    if group == "in-domain":
        return _canonical_test(grid, group, seed)
    return list(group_blocks(grid)[group])


def _expected_test(grid: Grid, protocol: str, group: str, seed: int) -> list[Cell]:
    return _block_test(grid, group, seed) if protocol == "block" else _canonical_test(grid, group, seed)


def _check_paper_grid(grid: Grid) -> None:
    needed_a = sorted({a for cells in PAPER_TABLE2.values() for a, _ in cells})
    needed_e = sorted({e for cells in PAPER_TABLE2.values() for _, e in cells})
    missing = [a for a in needed_a if a not in grid.agents] + [e for e in needed_e if e not in grid.envs]
    if missing:
        raise BenchError(
            f"the paper protocol (Table 2) needs agents {','.join(needed_a)} and envs {','.join(needed_e)}; "
            f"this grid lacks {', '.join(missing)}",
            grid.source,
            "agents" if any(m in needed_a for m in missing) else "envs",
        )


def make_split(grid: Grid, protocol: str, group: str, seed: int = 0) -> Split:
    """Build the split of ``group`` under ``protocol`` for ``grid`` (validated, warnings attached).

    Training set (every protocol): every grid cell that is not a test cell of this group.
    """
    protocol, group = normalize_protocol(protocol), normalize_group(group)
    if protocol == "paper":
        _check_paper_grid(grid)
        test = list(PAPER_TABLE2[group])
        split_seed: int | None = None
    else:
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise BenchError(f"expected a non-negative integer, got {seed!r}", None, "--seed")
        test = _expected_test(grid, protocol, group, seed)
        split_seed = seed
    train = [c for c in sorted(grid.cells) if c not in test]
    split = Split(protocol, group, split_seed, grid.hash(), train, test)
    bad = _definition1_violation(train, test)
    if bad is not None:  # unreachable for every protocol on a grid that passed the checks above
        raise BenchError(f"Definition 1 (Eq. 1) fails for the {protocol} {group} split: {bad}", grid.source, group)
    split.warnings = split_warnings(split, grid)
    return split


def _command(protocol: str, seed: int | None) -> str:
    cmd = f"modp-bench make-splits --protocol {protocol}"
    return cmd if seed is None else f"{cmd} --seed {seed}"


def render_split(split: Split, grid: Grid) -> str:
    """The exact file text of ``split`` (deterministic: fixed field order, fixed cell order, fixed style)."""
    if split.protocol == "paper":
        how = "test: Table 2 of the MoDP paper, verbatim and in its order (alpha_i -> a_i, epsilon_j -> e_j)"
    elif split.protocol == "block" and split.group != "in-domain":
        how = (
            f"test: all {len(split.test)} cells of the {split.group} block ({_describe_block(grid, split.group)}), "
            "see docs/splits.md"
        )
    else:
        how = (
            f"test: {len(split.test)} cells of the {split.group} block ({_describe_block(grid, split.group)}) "
            "drawn with random.Random(seed), see docs/splits.md"
        )
    header = [
        f"# Generated by `{_command(split.protocol, split.seed)}` (grid {grid.name}); do not edit, regenerate.",
        "# Definition 1 (Eq. 1) of the MoDP paper: every test agent and env appears in train; train and test "
        "are disjoint.",
        f"# {how}",
        "# train: every other cell of the grid",
    ]
    body = {
        "protocol": split.protocol,
        "group": split.group,
        "seed": split.seed,
        "grid_hash": split.grid_hash,
        "test": [list(c) for c in split.test],
        "train": [list(c) for c in split.train],
    }
    dumped = yaml.safe_dump(body, sort_keys=False, default_flow_style=None, width=10_000, allow_unicode=False)
    return "\n".join(header) + "\n" + dumped


# ---------------------------------------------------------------------------------------------------------
# Validation


def _cells(raw: Any, key: str, grid: Grid, file: str) -> list[Cell]:
    if not isinstance(raw, list):
        raise BenchError(f"expected a list of [agent, env], got {type(raw).__name__}", file, key)
    out: list[Cell] = []
    seen: dict[Cell, int] = {}
    for i, item in enumerate(raw):
        where = f"{key}[{i}]"
        if not (isinstance(item, list) and len(item) == 2 and all(isinstance(x, str) for x in item)):
            raise BenchError(f"expected [agent, env] (two ids), got {item!r}", file, where)
        a, e = item
        if a not in grid.agents:
            raise BenchError(f"agent {a!r} is not in the grid (known: {', '.join(grid.agents)})", file, where)
        if e not in grid.envs:
            raise BenchError(f"env {e!r} is not in the grid (known: {', '.join(grid.envs)})", file, where)
        if (a, e) in seen:
            raise BenchError(f"duplicate cell ({a},{e}), already {key}[{seen[(a, e)]}]", file, where)
        seen[(a, e)] = i
        out.append((a, e))
    return out


def validate_split(raw: Any, grid: Grid, file: str | Path) -> Split:
    """Validate parsed split data against ``grid``; raise a one-line :class:`BenchError` on the first failure.

    Rules: all fields present, typed, none unknown; known protocol and group; ``grid_hash`` matches; every cell
    is ``[agent, env]`` with ids in the grid, no duplicates; test non-empty; and Definition 1 (Eq. 1):
    train and test disjoint, every test agent and every test env in some training cell. Splits must also cover
    the grid (train + test = all cells), which catches truncated files.
    """
    file = str(file)
    if not isinstance(raw, dict):
        got = "an empty file" if raw is None else type(raw).__name__
        raise BenchError(f"top level must be a mapping of {', '.join(_FIELDS)}; got {got}", file)
    for key in raw:
        if key not in _FIELDS:
            raise BenchError(f"unknown field (expected: {', '.join(_FIELDS)})", file, str(key))
    for key, typ in _FIELDS.items():
        if key not in raw:
            raise BenchError(f"missing required field ({typ})", file, key)
    for key in ("protocol", "group", "grid_hash"):
        if not isinstance(raw[key], str):
            raise BenchError(f"expected a string, got {type(raw[key]).__name__}", file, key)
    try:
        protocol = normalize_protocol(raw["protocol"])
    except BenchError as exc:
        raise BenchError(exc.message, file, "protocol") from None
    try:
        group = normalize_group(raw["group"])
    except BenchError as exc:
        raise BenchError(exc.message, file, "group") from None
    seed = raw["seed"]
    if protocol == "paper" and seed is not None:
        raise BenchError(f"the paper protocol has no random draw: expected null, got {seed!r}", file, "seed")
    if protocol in SEEDED_PROTOCOLS and (isinstance(seed, bool) or not isinstance(seed, int) or seed < 0):
        raise BenchError(f"expected a non-negative integer, got {seed!r}", file, "seed")
    if raw["grid_hash"] != grid.hash():
        raise BenchError(
            f"split made for grid {raw['grid_hash']!r}, but {grid.source or 'the grid'} hashes to {grid.hash()!r} "
            f"(regenerate: modp-bench make-splits --protocol {protocol} --force)",
            file,
            "grid_hash",
        )
    test = _cells(raw["test"], "test", grid, file)
    train = _cells(raw["train"], "train", grid, file)
    if not test:
        raise BenchError("no test cells", file, "test")
    train_set = set(train)
    train_agents = {a for a, _ in train}
    train_envs = {e for _, e in train}
    for i, (a, e) in enumerate(test):
        where = f"test[{i}]"
        if (a, e) in train_set:
            raise BenchError(f"cell ({a},{e}) is also in train (Definition 1: test cells are unseen)", file, where)
        if a not in train_agents:
            raise BenchError(f"agent {a!r} appears in no training cell (Definition 1, Eq. 1)", file, where)
        if e not in train_envs:
            raise BenchError(f"env {e!r} appears in no training cell (Definition 1, Eq. 1)", file, where)
    test_set = set(test)
    missing = [c for c in sorted(grid.cells) if c not in train_set and c not in test_set]
    if missing:
        raise BenchError(
            f"{len(missing)} grid cell(s) are in neither train nor test, e.g. ({missing[0][0]},{missing[0][1]}); "
            f"the {protocol} protocol trains on every non-test cell (truncated file?)",
            file,
            "train",
        )
    path = Path(file)
    if path.stem in _GROUP_ALIASES and normalize_group(path.stem) != group:
        raise BenchError(f"file name says {normalize_group(path.stem)!r} but the field says {group!r}", file, "group")
    if path.parent.name in PROTOCOLS and path.parent.name != protocol:
        raise BenchError(f"folder says {path.parent.name!r} but the field says {protocol!r}", file, "protocol")
    split = Split(protocol, group, seed, raw["grid_hash"], train, test, source=file)
    split.warnings = split_warnings(split, grid)
    return split


def load_split(path: str | Path, grid: Grid) -> Split:
    """Read and validate a split file (see :func:`validate_split`); a missing file names the command to run."""
    path = Path(path)
    if not path.exists():
        hint = f" (run: modp-bench make-splits --protocol {path.parent.name})" if path.parent.name in PROTOCOLS else ""
        raise BenchError(f"split file not found{hint}", path)
    return validate_split(load_yaml(path), grid, path)


def split_warnings(split: Split, grid: Grid) -> list[str]:
    """Non-fatal findings: test cells outside the group's Fig. 5 block, cells held out in several Table-2 groups,
    and files that differ from what their protocol would generate."""
    out: list[str] = []
    block = set(group_blocks(grid)[split.group])
    for a, e in split.test:
        if (a, e) not in block:
            home = block_of(grid, (a, e))
            out.append(
                f"{split.group} cell ({a},{e}) lies in the {home} block ({_describe_block(grid, home)}), "
                f"not the {split.group} block ({_describe_block(grid, split.group)})"
            )
    n_block = sum(c in block for c in split.test)
    if n_block < min(HELD_OUT_PER_GROUP, len(block)):
        out.append(
            f"only {n_block} of the {len(split.test)} {split.group} test cells lie in the {split.group} block "
            f"({len(block)} cells)"
        )
    if split.protocol == "paper":
        for a, e in split.test:
            groups = [g for g, cells in PAPER_TABLE2.items() if (a, e) in cells]
            if len(groups) > 1:
                out.append(f"({a},{e}) is held out in {len(groups)} groups of Table 2: {', '.join(groups)}")
        if list(split.test) != list(PAPER_TABLE2[split.group]):
            out.append(f"test cells differ from the paper's Table 2 {split.group} list")
    elif split.seed is not None:
        try:
            expected = _expected_test(grid, split.protocol, split.group, split.seed)
        except BenchError:
            expected = None
        if expected is not None and sorted(split.test) != expected:
            out.append(f"test cells differ from the draw of `{_command(split.protocol, split.seed)}`")
    return out


# ---------------------------------------------------------------------------------------------------------
# Commands


def _fmt(cells: Sequence[Cell]) -> str:
    return " ".join(cell_key(a, e) for a, e in cells)


def make_splits_cmd(protocol: str, seed: int, out: Path, force: bool, grid_path: Path | None) -> None:
    """``modp-bench make-splits``: write ``<out>/<protocol>/<group>.yaml`` for the four groups.

    All four files are built and validated, and every existing target compared, before anything is written:
    a differing file without ``--force`` is a :class:`BenchError` and nothing changes. Identical files are left
    alone ("unchanged").
    """
    from rich.console import Console
    from rich.table import Table

    console = Console()
    protocol = normalize_protocol(protocol)
    grid = load_grid(grid_path)
    check_out_dir(out, "--out")  # too long, a file, read-only: one line before anything is built
    if protocol == "paper" and seed != 0:
        console.print(f"note: the paper protocol has no random draw; --seed {seed} is ignored", markup=False)
    planned: list[tuple[Split, Path, str, str]] = []
    conflicts: list[Path] = []
    for group in GROUPS:
        split = make_split(grid, protocol, group, seed)
        text = render_split(split, grid)
        path = split_path(out, protocol, group)
        validate_split(yaml.safe_load(text), grid, path)  # never write a file check-splits would reject
        if path.is_dir():
            raise BenchError("is a directory, not a split file", path)
        if path.parent.exists() and not path.parent.is_dir():
            raise BenchError("is a file, expected a folder for split files", path.parent, "--out")
        if not path.exists():
            status = "written"
        elif path.read_bytes() == text.encode():
            status = "unchanged"
        elif force:
            status = "overwritten"
        else:
            status = "differs"
            conflicts.append(path)
        planned.append((split, path, text, status))
    if conflicts:
        others = f" (and {len(conflicts) - 1} more)" if len(conflicts) > 1 else ""
        raise BenchError(
            f"exists and differs from the generated split{others}; nothing written (use --force to overwrite)",
            conflicts[0],
        )
    for _split, path, text, status in planned:
        if status in ("written", "overwritten"):
            ensure_dir(path.parent, "--out")
            tmp = path.with_name(f".{path.name}.tmp")
            tmp.write_bytes(text.encode())
            os.replace(tmp, path)
    table = Table(title=f"make-splits --protocol {protocol} -> {out} (grid {grid.name}, hash {grid.hash()})")
    for col in ("group", "test cells", "train", "split hash", "status", "warnings"):
        table.add_column(col, no_wrap=col != "test cells")
    for split, _path, _text, status in planned:
        table.add_row(
            split.group,
            _fmt(split.test),
            str(len(split.train)),
            split.split_hash(),
            status,
            str(len(split.warnings)),
        )
    console.print(table)
    for split, path, _text, _status in planned:
        for w in split.warnings:
            console.print(f"warning: {path}: {w}", markup=False, highlight=False, soft_wrap=True)


def check_splits_cmd(files: Sequence[Path], grid_path: Path | None) -> int:
    """``modp-bench check-splits``: validate each file; 0 when all are valid (warnings allowed), 2 on the first
    invalid one (its one-line error on stderr)."""
    from rich.console import Console

    console = Console()
    errors = Console(stderr=True)
    grid = load_grid(grid_path)
    for path in files:
        try:
            split = load_split(path, grid)
        except BenchError as exc:
            errors.print(f"error: {exc}", style="red", markup=False, highlight=False, soft_wrap=True)
            return 2
        console.print(
            f"OK {path}: {split.protocol}/{split.group}, {len(split.train)} train, {len(split.test)} test "
            f"{_fmt(split.test)}, split hash {split.split_hash()}, {len(split.warnings)} warning(s)",
            markup=False,
            highlight=False,
            soft_wrap=True,
        )
        for w in split.warnings:
            console.print(f"  warning: {w}", style="yellow", markup=False, highlight=False, soft_wrap=True)
    return 0
