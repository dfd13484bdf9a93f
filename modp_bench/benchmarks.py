"""``modp-bench bench``: micro-benchmarks (not tests).

``train``: optimiser steps/s of the HPT policy for each model size of ``baselines/hpt.yaml`` on synthetic
batches shaped like the grid (the real per-cell dims from :func:`~modp_bench.grid.make.cell_dims`, the
training cells of the canonical cross-domain split, the quick profile's batch); writes
``results/bench_train.md``. ``modp``: MoDP's routing costs (:mod:`modp_bench.benchmarks_modp`). ``routing``: a
trained MoDP run evaluated with its top-k routing and with the exact mixture (:mod:`modp_bench.benchmarks_routing`).
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import torch
from rich.console import Console
from rich.table import Table

from . import provenance
from .errors import BenchError


def bench_cmd(
    what: str,
    steps: int,
    out: Path,
    run: Path | None = None,
    episodes: int = 30,
    grid_path: Path | None = None,
) -> None:
    if what == "routing":
        from .benchmarks_routing import bench_routing

        if run is None:
            raise BenchError("the routing bench needs a MoDP run folder", None, "--run")
        bench_routing(Path(run), episodes, Path(out), grid_path=grid_path)
        return
    if steps <= 0:
        raise BenchError("must be positive", None, "--steps")
    if what == "train":
        bench_train(steps, Path(out))
    elif what == "modp":
        from .benchmarks_modp import bench_modp

        bench_modp(steps, Path(out))
    else:
        raise BenchError(f"unknown benchmark {what!r} (known: train, modp, routing)", None, "what")


def _grid_dims(cells: list[tuple[str, str]]) -> tuple[dict, dict, dict]:
    from .grid.config import load_grid
    from .grid.make import cell_dims

    grid = load_grid()
    agent_dims, env_dims, action_dims = {}, {}, {}
    for agent in sorted({a for a, _ in cells}):
        d = cell_dims(grid, agent, next(e for a, e in cells if a == agent))
        agent_dims[agent], action_dims[agent] = d["agent_obs"], d["action"]
    for env in sorted({e for _, e in cells}):
        env_dims[env] = cell_dims(grid, next(a for a, e in cells if e == env), env)["env_obs"]
    return agent_dims, env_dims, action_dims


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize()


def _synthetic_batches(cells, dims, per_cell: int, horizon: int, gen: torch.Generator) -> list[dict]:
    agent_dims, env_dims, action_dims = dims
    return [
        {
            "agent": a,
            "env": e,
            "agent_obs": torch.randn(per_cell, agent_dims[a], generator=gen),
            "env_obs": torch.randn(per_cell, env_dims[e], generator=gen),
            "actions": torch.rand(per_cell, horizon, action_dims[a], generator=gen) * 2 - 1,
            "valid": torch.ones(per_cell, horizon, dtype=torch.bool),
        }
        for a, e in cells
    ]


def bench_train(steps: int, out: Path, console: Console | None = None) -> Path:
    """Time ``steps`` optimiser steps (after 2 warm-up steps) per model size; write ``out/bench_train.md``."""
    from .data.dataset import to_device
    from .methods import load_method, resolve_method
    from .models.hpt import HPTPolicy, ModelConfig
    from .train import TrainConfig, build_optimizer

    console = console or Console()
    raw, _ = load_method("hpt")
    quick, _ = resolve_method("hpt", "quick")
    batch = int(quick["train"]["batch_size"])
    from .grid.config import load_grid
    from .splits import load_split, split_path

    grid = load_grid()
    try:
        cells = list(load_split(split_path("splits", "canonical", "cross-domain"), grid).train)
    except BenchError:
        cells = grid.cells[:20]
    dims = _grid_dims(cells)
    per_cell = max(1, batch // len(cells))
    threads = torch.get_num_threads()
    load = os.getloadavg()[0]
    device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
    rows = []
    for size, model in raw["model_sizes"].items():
        torch.manual_seed(0)
        m = ModelConfig(**model)
        policy = HPTPolicy(m, *dims).to(device)
        opt = build_optimizer(policy, TrainConfig(steps=steps + 2))
        gen = torch.Generator().manual_seed(0)
        batches = to_device(_synthetic_batches(cells, dims, per_cell, m.horizon, gen), device)
        for i in range(steps + 2):
            if i == 2:
                _sync(device)
                t0 = time.perf_counter()
            loss, _ = policy.compute_loss(batches)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
        _sync(device)
        dt = (time.perf_counter() - t0) / steps
        n_params = sum(p.numel() for p in policy.parameters())
        trunk_params = sum(p.numel() for p in policy.trunk.parameters())
        rows.append((size, m, n_params, trunk_params, dt, per_cell * len(cells) / dt))
        console.print(f"{size}: {1 / dt:.2f} steps/s, {per_cell * len(cells) / dt:.0f} samples/s")

    table = Table(title=f"HPT training speed ({len(cells)} cells x {per_cell} samples, {threads} torch threads)")
    for col in ("size", "d / blocks / heads / latents", "params (trunk)", "s/step", "steps/s", "samples/s"):
        table.add_column(col)
    lines = [
        "# HPT training speed per model size",
        "",
        f"Synthetic batches shaped like the grid: the {len(cells)} training cells of the canonical cross-domain "
        f"split, {per_cell} samples per cell (the quick profile's batch of {batch}), real per-cell dims; "
        f"{steps} timed AdamW steps after 2 warm-up steps, on {device.type.upper()} ({threads} torch CPU thread(s); "
        f"load average {load:.1f} at the start: the machine may be shared).",
        "",
        "| size | d / blocks / heads / latents | params (trunk) | s/step | steps/s | samples/s |",
        "|---|---|---|---:|---:|---:|",
    ]
    for size, m, n, nt, dt, sps in rows:
        shape = f"{m.d_model} / {m.n_blocks} / {m.n_heads} / {m.n_latents}"
        params = f"{n / 1e6:.2f}M ({nt / 1e6:.2f}M)"
        table.add_row(size, shape, params, f"{dt:.3f}", f"{1 / dt:.2f}", f"{sps:.0f}")
        lines.append(f"| {size} | {shape} | {params} | {dt:.3f} | {1 / dt:.2f} | {sps:.0f} |")
    console.print(table)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "bench_train.md"
    path.write_text("\n".join(lines) + "\n" + provenance.markdown_footer(provenance.collect()))
    console.print(f"wrote {path}")
    return path
