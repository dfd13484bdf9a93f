"""``modp-bench bench train``: optimiser steps/s and CPU time per sample of methods at their recipes (by default
hpt, modp and mlp, and hpt, mlp under the per-agent interface; ``--methods`` names any, plugins included) on
synthetic batches shaped like the grid."""

from __future__ import annotations

import os
import time
from pathlib import Path

import torch
from rich.console import Console
from rich.table import Table

from .. import provenance
from ..config import RunConfig
from ..errors import BenchError
from ..policies import hook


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


def _interface_dims(grid, cells: list[tuple[str, str]], interface) -> tuple[dict, dict, dict]:
    """Real per-cell dims under ``interface``: one observation of each agent's and env's first cell, encoded."""
    from ..grid.make import make_cell_env
    from ..interface import obs_arrays

    agent_dims, env_dims, action_dims = {}, {}, {}
    for a, e in cells:
        if a in agent_dims and e in env_dims:
            continue
        env = make_cell_env(grid, a, e)
        try:
            obs, _ = env.reset(seed=0)
            ao, eo = interface.encode_obs(obs_arrays(obs), a, e)
            agent_dims[a], env_dims[e] = ao.shape[1], eo.shape[1]
            action_dims[a] = int(env.action_space.shape[-1])
        finally:
            env.close()
    return agent_dims, env_dims, action_dims


class _Batches:
    """The ``sample`` / ``cells`` of a ChunkDataset over fixed synthetic batches (for MoDP's ``prepare``)."""

    def __init__(self, batches: list[dict]) -> None:
        self.batches, self.cells = batches, [(b["agent"], b["env"]) for b in batches]

    def sample(self, batch_size: int, generator: torch.Generator, batch_per_cell: int = 0) -> list[dict]:
        return self.batches


def _time_steps(policy: torch.nn.Module, batches: list[dict], steps: int, device: torch.device) -> tuple[float, float]:
    """(wall s, process CPU s) per optimiser step, after 2 warm-up steps."""
    from ..train import TrainConfig, build_optimizer

    opt = build_optimizer(policy, TrainConfig(steps=steps + 2))
    policy.train()
    for i in range(steps + 2):
        if i == 2:
            _sync(device)
            t0, c0 = time.perf_counter(), time.process_time()
        loss, _ = policy.compute_loss(batches)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if hasattr(policy, "after_step"):
            policy.after_step(i + 1)
    _sync(device)
    return (time.perf_counter() - t0) / steps, (time.process_time() - c0) / steps


#: The default comparison: (method, interface or None for the method file's own).
DEFAULT_METHODS = "hpt,modp,mlp,hpt@per-agent,mlp@per-agent"


def parse_methods(text: str) -> list[tuple[str, RunConfig, Path]]:
    """``NAME[@INTERFACE],...`` -> (name, resolved config, method file) each, every name and interface checked
    before anything is timed."""
    from ..methods import check_config, resolve_method

    out = []
    for item in [t.strip() for t in str(text).split(",") if t.strip()]:
        method, _, interface = item.partition("@")
        raw, path = resolve_method(method, "quick", overrides={"interface": interface} if interface else {})
        cfg = check_config(raw, path)
        if not cfg.spec.trains:
            raise BenchError(f"policy {cfg.policy!r} does not train", path, "--methods")
        out.append((method, cfg.with_run(seed=0), path))
    if not out:
        raise BenchError("no methods given", None, "--methods")
    return out


def bench_train(steps: int, out: Path, console: Console | None = None, methods: str = DEFAULT_METHODS) -> Path:
    """Time ``steps`` optimiser steps (after 2 warm-up steps) of each of ``methods`` at its recipe on synthetic
    batches of the real dims; write ``out/bench_train.md``."""
    from ..data.dataset import to_device
    from ..grid.config import load_grid
    from ..interface import get_interface
    from ..methods import resolve_method
    from ..pipeline import build_policy
    from ..policies import build_policy_model
    from ..splits import load_split, split_path

    console = console or Console()
    grid = load_grid()
    todo = parse_methods(methods)
    for _, cfg, path in todo:
        get_interface(str(cfg.interface), grid, str(path))
    try:
        cells = list(load_split(split_path("splits", "canonical", "cross-domain"), grid).train)
    except BenchError:
        cells = grid.cells[:20]
    threads = torch.get_num_threads()
    load = os.getloadavg()[0]
    device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
    rows = []
    dims_cache: dict[str, tuple] = {}
    for method, cfg, path in todo:
        iface = get_interface(str(cfg.interface), grid)
        if cfg.interface not in dims_cache:
            dims_cache[str(cfg.interface)] = _interface_dims(grid, cells, iface)
        dims = dims_cache[str(cfg.interface)]
        sharing = iface.sharing(sorted(dims[0]), sorted(dims[1]), dims[2])
        per_cell = cfg.train.batch_per_cell or max(1, cfg.train.batch_size // len(cells))
        horizon = int(cfg.model.horizon)
        gen = torch.Generator().manual_seed(0)
        batches = to_device(_synthetic_batches(cells, dims, per_cell, horizon, gen), device)
        base = None
        if cfg.base_method:  # an untrained policy of the base method's shape
            base_cfg, base_file = resolve_method(cfg.base_method, "quick", overrides={"interface": str(cfg.interface)})
            torch.manual_seed(0)
            base = build_policy_model(base_cfg["policy"], base_cfg["model"], dims, sharing, base_file)
        policy = build_policy(cfg, dims, base, path, console, sharing)
        policy = policy.to(device)
        prepare = hook(policy, "prepare")
        if prepare is not None:
            prepare(_Batches(batches))
        wall, cpu = _time_steps(policy, batches, steps, device)
        n = per_cell * len(cells)
        rows.append((method, cfg.interface, per_cell, n, wall, cpu))
        console.print(f"{method} ({cfg.interface}): {1 / wall:.2f} steps/s, {n / wall:.0f} samples/s")

    table = Table(title=f"Training speed ({len(cells)} cells, {threads} torch threads)")
    header = ("method", "interface", "samples/cell", "s/step", "samples/s", "CPU ms/sample")
    for col in header:
        table.add_column(col)
    lines = [
        "# Training speed per method at its recipe",
        "",
        f"Synthetic batches shaped like the grid: the {len(cells)} training cells of the canonical cross-domain "
        "split, each method's samples per cell per step (`train.batch_per_cell`), the real per-cell dims under "
        f"each interface; {steps} timed AdamW steps after 2 warm-up steps, on {device.type.upper()} ({threads} "
        f"torch CPU thread(s); load average {load:.1f} at the start: the machine may be shared). MoDP is built on "
        "an untrained HPT of the same shape and runs its mask initialisation first (not timed). "
        f"Command: `modp-bench bench train --steps {steps} --methods {methods}`.",
        "",
        "| " + " | ".join(header) + " |",
        "|---|---|---:|---:|---:|---:|",
    ]
    for method, iface, per_cell, n, wall, cpu in rows:
        vals = (method, iface, str(per_cell), f"{wall:.3f}", f"{n / wall:.0f}", f"{1000 * cpu / n:.3f}")
        table.add_row(*vals)
        lines.append("| " + " | ".join(vals) + " |")
    console.print(table)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "bench_train.md"
    path.write_text("\n".join(lines) + "\n" + provenance.markdown_footer(provenance.collect()))
    console.print(f"wrote {path}")
    return path
