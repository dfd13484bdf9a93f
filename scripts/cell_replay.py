"""What the scripts that replay one cell with a finished run's policy and the cell's expert share: their common
arguments and the env, policy and expert they open (scripts/joint_limit_trace.py, scripts/handover.py)."""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
import yaml

from modp_bench.errors import BenchError
from modp_bench.evaluate import PolicyActor
from modp_bench.experts import expert_for
from modp_bench.grid.config import load_grid
from modp_bench.grid.make import make_cell_env
from modp_bench.interface import get_interface
from modp_bench.pipeline import load_policy_run


def parser(doc: str) -> argparse.ArgumentParser:
    """RUN, --cell, --episodes and --seeds; the caller adds its own."""
    ap = argparse.ArgumentParser(description=doc.splitlines()[0])
    ap.add_argument("run", type=Path, help="a finished run folder with its checkpoint.pt")
    ap.add_argument("--cell", required=True)
    ap.add_argument("--episodes", type=int, default=30)
    ap.add_argument("--seeds", default="selection", help="evaluation | selection")
    return ap


@dataclass
class CellReplay:
    grid: Any
    agent: str
    env_id: str
    env: Any
    policy: PolicyActor
    expert: Any
    steps: int  # the env's episode limit


def open_cell(run: Path, cell: str) -> CellReplay:
    """The cell's env, the run's policy (through the interface it was trained with) and the cell's expert; bad
    input exits with the one-line error before any episode runs."""
    torch.set_num_threads(1)
    try:
        grid = load_grid()
        cells = grid.parse_cells(cell)
        if len(cells) != 1:
            raise BenchError(f"one cell, not {len(cells)}", None, "--cell")
        [(agent, env_id)] = cells
        net, normalizers = load_policy_run(run, torch.device("cpu"))
        interface = yaml.safe_load((run / "config.yaml").read_text()).get("interface", "shared")
    except BenchError as exc:
        raise SystemExit(f"error: {exc}") from None
    policy = PolicyActor(net, normalizers, agent, env_id, interface=get_interface(interface, grid))
    return CellReplay(
        grid=grid,
        agent=agent,
        env_id=env_id,
        env=make_cell_env(grid, agent, env_id),
        policy=policy,
        expert=expert_for(grid, agent, env_id),
        steps=grid.envs[env_id].max_episode_steps,
    )
