"""Split files (Definition 1 / Eq. 1, Table 2, Fig. 5): regeneration, validator, CLI. No simulator needed."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from modp_bench.cli import app
from modp_bench.errors import BenchError
from modp_bench.grid.config import DEFAULT_GRID, load_grid
from modp_bench.runtime import REPO_ROOT
from modp_bench.splits import (
    GROUPS,
    group_blocks,
    load_split,
    make_split,
    normalize_group,
    split_path,
)

SPLITS = REPO_ROOT / "splits"
runner = CliRunner()

# Table 2 of the paper, typed again here from the paper text (alpha_i -> a_i, epsilon_j -> e_j).
TABLE2 = {
    "in-domain": [["a2", "e1"], ["a3", "e3"], ["a2", "e2"], ["a3", "e1"], ["a1", "e1"]],
    "cross-agent": [["a5", "e3"], ["a4", "e1"], ["a4", "e3"], ["a5", "e1"], ["a4", "e2"]],
    "cross-env": [["a3", "e3"], ["a2", "e3"], ["a3", "e4"], ["a2", "e4"], ["a1", "e5"]],
    "cross-domain": [["a3", "e3"], ["a3", "e5"], ["a4", "e5"], ["a4", "e3"], ["a5", "e4"]],
}


@pytest.fixture(scope="module")
def grid():
    return load_grid()


def cli(*args: str):
    return runner.invoke(app, [str(a) for a in args])


def statuses(output: str) -> list[str]:
    """The status column of make-splits' summary table, one entry per group."""
    return re.findall(r"│ (written|overwritten|unchanged)\s+│", output)


def all_cells(grid) -> list[list[str]]:
    return [[a, e] for a, e in sorted(grid.cells)]


# --- regeneration --------------------------------------------------------------------------------------


@pytest.mark.parametrize("protocol", ["canonical", "paper", "block"])
def test_committed_splits_regenerate_byte_identically(tmp_path: Path, protocol: str) -> None:
    res = cli("make-splits", "--protocol", protocol, "--out", tmp_path)
    assert res.exit_code == 0, res.output
    made = sorted(p.name for p in (tmp_path / protocol).iterdir())
    committed = sorted(p.name for p in (SPLITS / protocol).iterdir())
    assert made == committed == sorted(f"{g}.yaml" for g in GROUPS)
    for name in made:
        assert (tmp_path / protocol / name).read_bytes() == (SPLITS / protocol / name).read_bytes(), name


@pytest.mark.parametrize("draw", sorted(p.name for p in (SPLITS / "draws").iterdir()))
def test_committed_split_draws_regenerate_byte_identically(tmp_path: Path, draw: str) -> None:
    """splits/draws/sN/<protocol>/ (the leaderboards' split draws, scripts/board_sweep.sh) is make-splits --seed N."""
    for folder in sorted((SPLITS / "draws" / draw).iterdir()):
        res = cli("make-splits", "--protocol", folder.name, "--seed", draw[1:], "--out", tmp_path)
        assert res.exit_code == 0, res.output
        made = sorted(p.name for p in (tmp_path / folder.name).iterdir())
        assert made == sorted(p.name for p in folder.iterdir()), folder
        for name in made:
            assert (tmp_path / folder.name / name).read_bytes() == (folder / name).read_bytes(), folder / name


def test_rerun_unchanged_refuse_then_force(tmp_path: Path) -> None:
    assert cli("make-splits", "--out", tmp_path).exit_code == 0
    first = tmp_path / "canonical" / "in-domain.yaml"
    last = tmp_path / "canonical" / "cross-domain.yaml"
    good_last = last.read_bytes()

    res = cli("make-splits", "--out", tmp_path)
    assert res.exit_code == 0 and statuses(res.output) == ["unchanged"] * 4, res.output

    # A differing last file and a missing first one: the refusal must write nothing at all.
    last.write_text(last.read_text().replace("[a4, e4]", "[a4, e1]", 1))
    edited = last.read_bytes()
    first.unlink()
    res = cli("make-splits", "--out", tmp_path)
    assert res.exit_code == 2
    assert str(last) in res.stderr and "--force" in res.stderr and len(res.stderr.strip().splitlines()) == 1
    assert not first.exists() and last.read_bytes() == edited

    res = cli("make-splits", "--out", tmp_path, "--force")
    assert res.exit_code == 0, res.output
    assert statuses(res.output) == ["written", "unchanged", "unchanged", "overwritten"], res.output
    assert last.read_bytes() == good_last
    assert first.read_bytes() == (SPLITS / "canonical" / "in-domain.yaml").read_bytes()


def test_other_seed_differs_and_needs_force(tmp_path: Path) -> None:
    assert cli("make-splits", "--out", tmp_path).exit_code == 0
    assert cli("make-splits", "--out", tmp_path, "--seed", "1").exit_code == 2
    assert cli("make-splits", "--out", tmp_path, "--seed", "1", "--force").exit_code == 0
    assert yaml.safe_load((tmp_path / "canonical" / "in-domain.yaml").read_text())["seed"] == 1


def test_yaml_order_of_grid_does_not_change_splits(tmp_path: Path) -> None:
    raw = yaml.safe_load(DEFAULT_GRID.read_text())
    raw["agents"] = dict(reversed(list(raw["agents"].items())))
    raw["envs"] = dict(reversed(list(raw["envs"].items())))
    g = tmp_path / "grid.yaml"
    g.write_text(yaml.safe_dump(raw, sort_keys=False))
    res = cli("make-splits", "--out", tmp_path / "s", "--grid", g)
    assert res.exit_code == 0, res.output
    for group in GROUPS:
        made = (tmp_path / "s" / "canonical" / f"{group}.yaml").read_bytes()
        assert made == (SPLITS / "canonical" / f"{group}.yaml").read_bytes()


# --- canonical protocol ----------------------------------------------------------------------------------


def test_fig5_blocks(grid) -> None:
    blocks = group_blocks(grid)
    fetch, fixed, drawers, tabletop = ["a1", "a2", "a3"], ["a4", "a5"], ["e1", "e2", "e3"], ["e4", "e5"]
    assert blocks["in-domain"] == [(a, e) for a in fetch for e in drawers]
    assert blocks["cross-agent"] == [(a, e) for a in fixed for e in drawers]
    assert blocks["cross-env"] == [(a, e) for a in fetch for e in tabletop]
    assert blocks["cross-domain"] == [(a, e) for a in fixed for e in tabletop]


@pytest.mark.parametrize("seed", range(12))
def test_canonical_draws_are_in_block_and_satisfy_definition1(grid, seed: int) -> None:
    blocks = group_blocks(grid)
    for group in GROUPS:
        s = make_split(grid, "canonical", group, seed)
        assert len(s.test) == min(5, len(blocks[group])) == len(set(s.test))
        assert set(s.test) <= set(blocks[group])
        assert sorted(s.train + s.test) == sorted(grid.cells) and not set(s.train) & set(s.test)
        assert {a for a, _ in s.test} <= set(s.train_agents) and {e for _, e in s.test} <= set(s.train_envs)
        assert s.warnings == []
        assert make_split(grid, "canonical", group, seed).test == s.test  # deterministic


@pytest.mark.parametrize("seed", range(4))
def test_block_protocol_holds_out_whole_cross_blocks(grid, seed: int) -> None:
    blocks = group_blocks(grid)
    for group in GROUPS:
        s = make_split(grid, "block", group, seed)
        expected = make_split(grid, "canonical", group, seed).test if group == "in-domain" else blocks[group]
        assert s.test == expected and s.protocol == "block" and s.seed == seed
        assert sorted(s.train + s.test) == sorted(grid.cells) and not set(s.train) & set(s.test)
        assert {a for a, _ in s.test} <= set(s.train_agents) and {e for _, e in s.test} <= set(s.train_envs)
        assert s.warnings == []
    # no fixed arm ever trains on a drawer in cross-agent, no Fetch on a tabletop task in cross-env
    assert not set(make_split(grid, "block", "cross-agent", seed).train) & set(blocks["cross-agent"])
    assert not set(make_split(grid, "block", "cross-env", seed).train) & set(blocks["cross-env"])


def test_block_file_with_a_trained_block_cell_is_flagged(tmp_path: Path, grid) -> None:
    raw = yaml.safe_load((SPLITS / "block" / "cross-agent.yaml").read_text())
    raw["train"].append(raw["test"].pop(0))
    f = tmp_path / "cross-agent.yaml"
    f.write_text(yaml.safe_dump(raw))
    s = load_split(f, grid)
    assert any("differ from the draw of `modp-bench make-splits --protocol block --seed 0`" in w for w in s.warnings)


def test_seeds_give_different_draws(grid) -> None:
    draws = {tuple(make_split(grid, "canonical", "in-domain", s).test) for s in range(10)}
    assert len(draws) > 1


def test_single_domain_grid_is_refused(tmp_path: Path) -> None:
    raw = yaml.safe_load(DEFAULT_GRID.read_text())
    for a in raw["agents"].values():
        a["domain"] = "fetch"
    g = tmp_path / "grid.yaml"
    g.write_text(yaml.safe_dump(raw))
    res = cli("make-splits", "--out", tmp_path / "s", "--grid", g)
    assert res.exit_code == 2
    assert f"{g}: agents.*.domain:" in res.stderr and "2 agent domains" in res.stderr
    assert not (tmp_path / "s").exists()


# --- paper protocol --------------------------------------------------------------------------------------


@pytest.mark.parametrize("group", GROUPS)
def test_paper_files_hold_table2_verbatim(grid, group: str) -> None:
    raw = yaml.safe_load((SPLITS / "paper" / f"{group}.yaml").read_text())
    assert raw["test"] == TABLE2[group]  # same cells, same order
    assert raw["seed"] is None
    assert sorted(raw["train"] + raw["test"]) == all_cells(grid)


def test_one_shared_training_set_would_break_definition1(grid) -> None:
    # Why the paper protocol trains per group: the cells held out by no group never contain e1.
    held = {tuple(c) for cells in TABLE2.values() for c in cells}
    shared = [c for c in grid.cells if c not in held]
    assert "e1" not in {e for _, e in shared}


def test_paper_warnings(grid) -> None:
    res = cli("check-splits", *sorted((SPLITS / "paper").glob("*.yaml")))
    assert res.exit_code == 0, res.output
    out = res.output
    for expected in [
        "cross-env cell (a3,e3) lies in the in-domain block",
        "cross-env cell (a2,e3) lies in the in-domain block",
        "cross-domain cell (a3,e3) lies in the in-domain block",
        "cross-domain cell (a3,e5) lies in the cross-env block",
        "cross-domain cell (a4,e3) lies in the cross-agent block",
        "(a3,e3) is held out in 3 groups of Table 2: in-domain, cross-env, cross-domain",
        "(a4,e3) is held out in 2 groups of Table 2: cross-agent, cross-domain",
        "only 2 of the 5 cross-domain test cells lie in the cross-domain block (4 cells)",
    ]:
        assert expected in out, expected
    assert out.count("warning:") == 12
    paper = load_split(SPLITS / "paper" / "in-domain.yaml", grid)
    assert paper.warnings == ["(a3,e3) is held out in 3 groups of Table 2: in-domain, cross-env, cross-domain"]


def test_canonical_files_check_clean(grid) -> None:
    res = cli("check-splits", *sorted((SPLITS / "canonical").glob("*.yaml")))
    assert res.exit_code == 0 and res.output.count("OK ") == 4 and "warning:" not in res.output, res.output


def test_hand_edited_canonical_test_is_flagged(tmp_path: Path, grid) -> None:
    raw = yaml.safe_load((SPLITS / "canonical" / "in-domain.yaml").read_text())
    moved = raw["train"].pop(raw["train"].index(["a1", "e1"]))
    raw["train"].append(raw["test"].pop(0))
    raw["test"].append(moved)
    f = tmp_path / "x.yaml"
    f.write_text(yaml.safe_dump(raw))
    s = load_split(f, grid)
    assert any(
        "differ from the draw of `modp-bench make-splits --protocol canonical --seed 0`" in w for w in s.warnings
    )


# --- validator -------------------------------------------------------------------------------------------


def _canonical_raw(group: str = "cross-domain") -> dict:
    return yaml.safe_load((SPLITS / "canonical" / f"{group}.yaml").read_text())


def _test_of(raw: dict, grid, test: list[list[str]]) -> dict:
    raw["test"] = test
    raw["train"] = [c for c in all_cells(grid) if c not in test]
    return raw


def _bad(kind: str, grid):
    """(file content, expected "field: message" fragment) for each kind of broken split."""
    raw = _canonical_raw()
    if kind == "unknown agent":
        raw["test"][2] = ["a9", "e4"]
        return raw, "test[2]: agent 'a9' is not in the grid"
    if kind == "unknown env":
        raw["train"][0] = ["a1", "e9"]
        return raw, "train[0]: env 'e9' is not in the grid"
    if kind == "overlap":
        raw["train"].append(raw["test"][1])
        return raw, "test[1]: cell (a4,e5) is also in train"
    if kind == "unseen test agent":
        return _test_of(raw, grid, [["a5", e] for e in ["e1", "e2", "e3", "e4", "e5"]]), (
            "test[0]: agent 'a5' appears in no training cell"
        )
    if kind == "unseen test env":
        return _test_of(raw, grid, [[a, "e5"] for a in ["a1", "a2", "a3", "a4", "a5"]]), (
            "test[0]: env 'e5' appears in no training cell"
        )
    if kind == "wrong grid hash":
        raw["grid_hash"] = "000000000000"
        return raw, "grid_hash: split made for grid '000000000000'"
    if kind == "missing field":
        del raw["seed"]
        return raw, "seed: missing required field"
    if kind == "wrong type":
        raw["seed"] = "zero"
        return raw, "seed: expected a non-negative integer"
    if kind == "paper seed":
        raw["protocol"] = "paper"
        return raw, "seed: the paper protocol has no random draw"
    if kind == "unknown field":
        raw["tset"] = []
        return raw, "tset: unknown field"
    if kind == "unknown group":
        raw["group"] = "cross-everything"
        return raw, "group: unknown group 'cross-everything'"
    if kind == "unknown protocol":
        raw["protocol"] = "mine"
        return raw, "protocol: unknown protocol 'mine'"
    if kind == "duplicate":
        raw["train"].append(raw["train"][3])
        return raw, "train[21]: duplicate cell (a1,e4), already train[3]"
    if kind == "bad cell":
        raw["test"][0] = ["a4", "e4", "e5"]
        return raw, "test[0]: expected [agent, env]"
    if kind == "empty test":
        raw["test"] = []
        return raw, "test: no test cells"
    if kind == "not a list":
        raw["train"] = "all"
        return raw, "train: expected a list of [agent, env]"
    if kind == "not a mapping":
        return [1, 2], "top level must be a mapping"
    if kind == "empty file":
        return "", "top level must be a mapping"
    text = (SPLITS / "canonical" / "cross-domain.yaml").read_text()
    if kind == "malformed YAML":
        return "protocol: canonical\ntest: [[a1, e1]\n", "malformed YAML"
    if kind == "truncated mid-line":
        return text[: text.rindex("[a5, e2]") + 4], "malformed YAML"
    if kind == "truncated at a line end":
        return text[: text.index("- [a5, e3]")], "train: 1 grid cell(s) are in neither train nor test, e.g. (a5,e3)"
    raise AssertionError(kind)


BAD_KINDS = [
    "unknown agent",
    "unknown env",
    "overlap",
    "unseen test agent",
    "unseen test env",
    "wrong grid hash",
    "missing field",
    "wrong type",
    "paper seed",
    "unknown field",
    "unknown group",
    "unknown protocol",
    "duplicate",
    "bad cell",
    "empty test",
    "not a list",
    "not a mapping",
    "empty file",
    "malformed YAML",
    "truncated mid-line",
    "truncated at a line end",
]


@pytest.mark.parametrize("kind", BAD_KINDS)
def test_validator_rejects(tmp_path: Path, grid, kind: str) -> None:
    content, expected = _bad(kind, grid)
    f = tmp_path / "bad.yaml"
    f.write_text(content if isinstance(content, str) else yaml.safe_dump(content, default_flow_style=None))
    good = SPLITS / "canonical" / "in-domain.yaml"
    res = cli("check-splits", good, f)
    assert res.exit_code == 2, res.output
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr
    assert lines[0].startswith(f"error: {f}: ") and expected in lines[0], lines[0]
    assert f"OK {good}" in res.stdout  # files before the bad one are still reported
    with pytest.raises(BenchError) as exc:
        load_split(f, grid)
    assert exc.value.file == str(f)


def test_file_name_must_match_group(tmp_path: Path, grid) -> None:
    f = tmp_path / "canonical" / "in-domain.yaml"
    f.parent.mkdir()
    f.write_bytes((SPLITS / "canonical" / "cross-env.yaml").read_bytes())
    res = cli("check-splits", f)
    assert res.exit_code == 2 and f"{f}: group: file name says 'in-domain'" in res.stderr


def test_missing_split_file_names_the_command(tmp_path: Path, grid) -> None:
    with pytest.raises(BenchError, match="make-splits --protocol canonical"):
        load_split(split_path(tmp_path, "canonical", "cross-domain"), grid)
    res = cli("check-splits", tmp_path / "nope.yaml")
    assert res.exit_code == 2 and "split file not found" in res.stderr


# --- names and CLI input ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("name", "short"),
    [
        ("in-domain", "in-domain"),
        ("In-domain", "in-domain"),
        ("cross-agent", "cross-agent"),
        ("Cross-Agent-Domain", "cross-agent"),
        ("cross_agent_domain", "cross-agent"),
        ("cross-env", "cross-env"),
        ("cross-env-domain", "cross-env"),
        ("cross-environment-domain", "cross-env"),
        ("Cross-Domain", "cross-domain"),
    ],
)
def test_normalize_group(name: str, short: str) -> None:
    assert normalize_group(name) == short


@pytest.mark.parametrize("name", ["", "cross", "domain", "cross-agents", "all"])
def test_normalize_group_rejects(name: str) -> None:
    with pytest.raises(BenchError) as exc:
        normalize_group(name)
    assert exc.value.field == "--group" and "known: in-domain, cross-agent, cross-env, cross-domain" in str(exc.value)


def test_split_path() -> None:
    assert split_path("splits", "canonical", "Cross-Agent-Domain") == Path("splits/canonical/cross-agent.yaml")
    with pytest.raises(BenchError, match="--protocol"):
        split_path("splits", "papers", "in-domain")
    with pytest.raises(BenchError, match="--group"):
        split_path("splits", "paper", "out-of-domain")


def test_split_hash_is_order_independent_and_content_sensitive(grid) -> None:
    s = load_split(SPLITS / "paper" / "cross-domain.yaml", grid)
    t = make_split(grid, "paper", "cross-domain")
    t.test = list(reversed(t.test))
    assert s.split_hash() == t.split_hash()
    assert s.split_hash() != load_split(SPLITS / "paper" / "cross-env.yaml", grid).split_hash()


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["--protocol", "papers"], "--protocol: unknown protocol 'papers' (known: canonical, paper, block)"),
        (["--seed", "-1"], "--seed: expected a non-negative integer"),
    ],
)
def test_make_splits_bad_input(tmp_path: Path, args: list[str], expected: str) -> None:
    res = cli("make-splits", "--out", tmp_path, *args)
    assert res.exit_code == 2 and expected in res.stderr, res.stderr
    assert list(tmp_path.iterdir()) == []
