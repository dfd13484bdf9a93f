"""Shared fixtures (keep this small): the packaged grid, a writer for edited copies of it, and a 2x2 sub-grid with
a split for end-to-end runs. Plain helper functions are in tests/helpers.py."""

from __future__ import annotations

import copy
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import yaml
from helpers import make_tiny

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
    """The 2x2 sub-grid and split of :func:`helpers.make_tiny` under the test's folder."""
    return make_tiny(tmp_path)
