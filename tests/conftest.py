"""Shared fixtures (keep this small): the packaged grid, a writer for edited copies of it, and a 2x2 sub-grid with
a split for end-to-end runs. Plain helper functions are in tests/helpers.py."""

from __future__ import annotations

import copy
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import yaml

from modp_bench.runtime import configure

configure()  # same asset lookup and thread defaults as the CLI


@pytest.fixture(scope="session")
def grid():
    """The packaged 5x5 grid (modp_bench/configs/grid.yaml)."""
    from modp_bench.grid.config import load_grid

    return load_grid()


@pytest.fixture
def write_grid(tmp_path: Path) -> Callable[[Callable[[dict], Any] | None], Path]:
    """``write_grid(edit)``: a copy of the packaged grid YAML with ``edit(raw_dict)`` applied, as a file path."""
    from modp_bench.grid.config import DEFAULT_GRID

    base = yaml.safe_load(DEFAULT_GRID.read_text())

    def write(edit: Callable[[dict], Any] | None = None, name: str = "grid.yaml") -> Path:
        raw = copy.deepcopy(base)
        if edit is not None:
            edit(raw)
        path = tmp_path / name
        path.write_text(yaml.safe_dump(raw, sort_keys=False))
        return path

    return write


@pytest.fixture
def tiny(tmp_path: Path) -> dict[str, Path]:
    """A 2x2 grid (xarm6, panda x PushCube, PlaceSphere) and a canonical cross-domain split holding out a5:e5
    (Definition 1 holds); ``demos`` and ``out`` are where the test's demonstrations and runs go."""
    from modp_bench.grid.config import DEFAULT_GRID, load_grid

    raw = yaml.safe_load(DEFAULT_GRID.read_text())
    raw["agents"] = {k: v for k, v in raw["agents"].items() if k in ("a4", "a5")}
    raw["envs"] = {k: v for k, v in raw["envs"].items() if k in ("e4", "e5")}
    grid_path = tmp_path / "grid.yaml"
    grid_path.write_text(yaml.safe_dump(raw, sort_keys=False))
    split = {
        "protocol": "canonical",
        "group": "cross-domain",
        "seed": 0,
        "grid_hash": load_grid(grid_path).hash(),
        "test": [["a5", "e5"]],
        "train": [["a4", "e4"], ["a4", "e5"], ["a5", "e4"]],
    }
    (tmp_path / "splits" / "canonical").mkdir(parents=True)
    (tmp_path / "splits" / "canonical" / "cross-domain.yaml").write_text(yaml.safe_dump(split))
    return {"grid": grid_path, "splits": tmp_path / "splits", "demos": tmp_path / "demos", "out": tmp_path / "runs"}
