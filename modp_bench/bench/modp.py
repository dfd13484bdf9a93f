"""``modp-bench bench modp``: MoDP's step-cost bars, measured side by side in one process.

Bars (not tests — timings depend on the machine and its load):

1. the default MoDP training step (``baselines/modp.yaml``: top-k routing) costs ≤ 3× an HPT step at the same
   trunk size (``ModelConfig`` of ``baselines/hpt.yaml``'s default size, its batch size);
2. the exact mixture computed batched (one trunk call over all K_α·K_ε pairs) takes ≤ 0.6× the time of the
   naive loop of K_α·K_ε forwards (Eq. 10 read literally: one masked π_base forward per pair and cell).

A training step = ``compute_loss`` + ``backward`` + gradient clipping + AdamW step + ``after_step``, on synthetic
balanced batches shaped like the grid (the training cells of the canonical cross-domain split, real per-cell dims
from :func:`~modp_bench.grid.make.cell_dims`, the quick profile's batch; the numbers, not the data, matter
here). Every configuration is timed in the same process, interleaved round by round so that a change of machine
load hits all of them alike; the median over rounds is reported. Writes
``<out>/bench_modp.md`` (with provenance) and ``<out>/bench_modp.json``.
"""

from __future__ import annotations

import json
import os
import statistics
import time
from pathlib import Path
from typing import Any

import torch

from .. import provenance
from ..models.hpt import ModelConfig

GAMMAS = (0.01, 0.05, 0.1)


class SyntheticDataset:
    """A ChunkDataset stand-in (``sample(batch_size, generator)``, ``cells``) with learnable compositional data.

    Agent observations ~ N(μ_α, 1), env observations ~ N(μ_ε, 1) (a per-agent / per-env mean, so that agents and
    envs differ in distribution, not only in size); the action chunk is ``tanh(A_α s_α + B_ε s_ε)`` repeated over
    the horizon, with a map per agent and per env — a compositional structure a policy can learn.
    """

    def __init__(self, cells: list[tuple[str, str]], dims: tuple[dict, dict, dict], horizon: int, per_cell: int = 512):
        g = torch.Generator().manual_seed(0)
        agent_dims, env_dims, action_dims = dims
        self.cells = list(cells)
        mu_a = {a: torch.randn(n, generator=g) * 0.5 for a, n in agent_dims.items()}
        mu_e = {e: torch.randn(n, generator=g) * 0.5 for e, n in env_dims.items()}
        maps_a = {a: torch.randn(n, action_dims[a], generator=g) / n**0.5 for a, n in agent_dims.items()}
        maps_e = {e: torch.randn(n, 12, generator=g) / n**0.5 for e, n in env_dims.items()}
        self.data = {}
        for a, e in self.cells:
            sa = mu_a[a] + torch.randn(per_cell, agent_dims[a], generator=g)
            se = mu_e[e] + torch.randn(per_cell, env_dims[e], generator=g)
            act = torch.tanh(sa @ maps_a[a] + (se @ maps_e[e])[:, : action_dims[a]])
            self.data[(a, e)] = {
                "agent_obs": sa,
                "env_obs": se,
                "actions": act.unsqueeze(1).expand(-1, horizon, -1).contiguous(),
                "valid": torch.ones(per_cell, horizon, dtype=torch.bool),
            }

    def per_cell(self, batch_size: int) -> int:
        return max(1, int(batch_size) // len(self.cells))

    def sample(self, batch_size: int, generator: torch.Generator) -> list[dict]:
        k = self.per_cell(batch_size)
        out = []
        for a, e in self.cells:
            arr = self.data[(a, e)]
            idx = torch.randint(arr["agent_obs"].shape[0], (k,), generator=generator)
            out.append({"agent": a, "env": e, **{n: v[idx] for n, v in arr.items()}})
        return out


def _hpt_setup() -> tuple[ModelConfig, int]:
    """The ModelConfig of baselines/hpt.yaml's default size and the quick profile's batch size."""
    from ..methods import resolve_method

    cfg, _ = resolve_method("hpt", "quick")
    return ModelConfig(**cfg["model"]), int(cfg["train"]["batch_size"])


def _grid_setup() -> tuple[list[tuple[str, str]], tuple[dict, dict, dict], list[tuple[str, str]]]:
    """Training cells of the canonical cross-domain split, real per-cell dims, and the split's test cells."""
    from ..grid.config import load_grid
    from ..runtime import configure
    from .dims import grid_dims

    configure()
    from ..splits import load_split, split_path

    grid = load_grid()
    split = load_split(split_path("splits", "canonical", "cross-domain"), grid)
    cells, test = list(split.train), list(split.test)
    return cells, grid_dims(sorted(set(cells) | set(test))), test


def _step_fn(policy: torch.nn.Module, dataset: SyntheticDataset, batch_size: int, seed: int):
    """One training step as train.py runs it (its AdamW groups, clipping, after_step)."""
    from ..train import TrainConfig, build_optimizer

    opt = build_optimizer(policy, TrainConfig())
    gen = torch.Generator().manual_seed(seed)
    hook = getattr(policy, "after_step", None)
    state = {"step": 0}
    policy.train()

    def step() -> dict[str, float]:
        batches = dataset.sample(batch_size, gen)
        loss, logs = policy.compute_loss(batches)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_([p for p in policy.parameters() if p.requires_grad], 1.0)
        opt.step()
        state["step"] += 1
        if hook is not None:
            hook(state["step"])
        return logs

    return step


def _mask_study(base: torch.nn.Module, dataset: SyntheticDataset, default: Any) -> dict:
    """What ``prepare`` gives on π_base: mask density per γ, the masks' cost in loss, what x carries, AEPD purity."""
    from ..models.modp import MoDPPolicy

    rows = {}
    for gamma in GAMMAS:
        torch.manual_seed(0)
        m = MoDPPolicy.from_base(base, {**default.to_dict(), "gamma": gamma})
        rows[str(gamma)] = m.prepare(dataset)
    # x: variance between agents / between envs / within cells, and the AEPD diagnostics after prepare
    batches = dataset.sample(64 * len(dataset.cells), torch.Generator().manual_seed(7))
    with torch.no_grad():
        _, x, segments = m._encode_batches(batches)
    per_cell = {(a, e): x[s:t] for s, t, a, e in segments}

    def between(key: int) -> float:
        groups = {}
        for cell, xs in per_cell.items():
            groups.setdefault(cell[key], []).append(xs)
        means = torch.stack([torch.cat(v).mean(0) for v in groups.values()])
        return float(means.var(0, unbiased=False).mean())

    within = float(torch.stack([xs.var(0, unbiased=False).mean() for xs in per_cell.values()]).mean())
    diag = m.diagnostics([(b["agent"], b["env"], b["agent_obs"], b["env_obs"]) for b in batches])
    return {
        "per_gamma": rows,
        "x_variance": {"between_agents": between(0), "between_envs": between(1), "within_cells": within},
        "diagnostics": {k: diag[k] for k in ("agent_purity", "env_purity", "leakage", "mean_normalised_entropy")},
    }


def bench_modp(
    steps: int = 20, out: Path | str = Path("results"), rounds_slow: int | None = None, pretrain_steps: int = 150
) -> dict:
    """Time HPT, default MoDP (top-k), exact batched and exact naive MoDP steps; write bench_modp.md/.json.

    π_base is an HPT trained ``pretrain_steps`` steps on the synthetic data; before timing, what ``prepare``
    gives on it is recorded for γ ∈ ``GAMMAS`` (:func:`_mask_study`). ``steps`` timed rounds of the fast
    configurations; the exact mixtures (≈ K² × the trunk work) get ``rounds_slow`` rounds (default
    ``max(3, steps // 4)``). Two untimed warm-up steps each.
    """
    from ..methods import resolve_method
    from ..models.hpt import HPTPolicy
    from ..models.modp import MoDPConfig, MoDPPolicy

    prov = provenance.collect()  # at the start: the commit whose code is measured
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(0)
    model_cfg, batch_size = _hpt_setup()
    modp_yaml, _ = resolve_method("modp", "quick")
    default = MoDPConfig.from_dict(modp_yaml.get("modp"), "baselines/modp.yaml")
    cells, dims, test_cells = _grid_setup()
    dataset = SyntheticDataset(cells, dims, model_cfg.horizon)
    base = HPTPolicy(model_cfg, *dims)
    # π_base: a short HPT training on the synthetic data (masks of a random network would mean nothing).
    hpt_step = _step_fn(base, dataset, batch_size, 0)
    for _ in range(pretrain_steps):
        hpt_logs = hpt_step()
    study = _mask_study(base, dataset, default)

    variants: dict[str, MoDPPolicy] = {}
    ref = MoDPPolicy.from_base(base, default.to_dict())
    ref.prepare(dataset)
    state = ref.state_dict()
    configs = {
        "modp_default": {},
        "modp_topk1": {"route_topk": 1},
        "modp_topk4": {"route_topk": 4},
        "modp_exact_batched": {"route_topk": 0, "route_impl": "batched"},
        "modp_exact_naive": {"route_topk": 0, "route_impl": "naive"},
    }
    for name, over in configs.items():
        m = MoDPPolicy.from_base(base, {**default.to_dict(), **over})
        m.load_state_dict(state)
        variants[name] = m

    runners = {"hpt": _step_fn(base, dataset, batch_size, 1)}
    runners.update({n: _step_fn(m, dataset, batch_size, 1) for n, m in variants.items()})
    slow = {"modp_exact_batched", "modp_exact_naive"}
    rounds_slow = rounds_slow or max(3, steps // 4)
    times: dict[str, list[float]] = {n: [] for n in runners}
    last_logs: dict[str, dict] = {}
    for fn in runners.values():  # warm-up
        fn()
        fn()
    for r in range(steps):
        for name, fn in runners.items():
            if name in slow and r >= rounds_slow:
                continue
            t0 = time.perf_counter()
            last_logs[name] = fn()
            times[name].append(time.perf_counter() - t0)

    # Inference: one action for one observation (what evaluation does every env step).
    def infer_fn(policy: torch.nn.Module):
        policy.eval()
        a, e = test_cells[0]  # a held-out cell
        ao, eo = torch.rand(1, dims[0][a]), torch.rand(1, dims[1][e])
        return lambda: policy.act(ao, eo, a, e) if hasattr(policy, "act") else policy(ao, eo, a, e)[:, 0]

    infer = {n: infer_fn(p) for n, p in [("hpt", base), *variants.items()] if n != "modp_exact_naive"}
    infer_times = {}
    for name, fn in infer.items():
        fn()
        ts = []
        for _ in range(max(5, steps)):
            t0 = time.perf_counter()
            fn()
            ts.append(time.perf_counter() - t0)
        infer_times[name] = statistics.median(ts)

    med = {n: statistics.median(t) for n, t in times.items()}
    ratio_default = med["modp_default"] / med["hpt"]
    ratio_exact = med["modp_exact_batched"] / med["modp_exact_naive"]
    result = {
        "model": model_cfg.to_dict(),
        "batch_size": batch_size,
        "cells": len(dataset.cells),
        "per_cell": dataset.per_cell(batch_size),
        "num_pairs": default.num_pairs,
        "default_route_topk": default.route_topk,
        "mask_keep": ref.mask_keep_fraction(),
        "pretrain_steps": pretrain_steps,
        "pretrain_final_loss": float(hpt_logs["loss"]) if pretrain_steps else None,
        "mask_study": study,
        "rounds": {n: len(t) for n, t in times.items()},
        "step_s_median": med,
        "step_s_all": times,
        "infer_s_median": infer_times,
        "route_mass": {n: last_logs[n].get("route_mass") for n in variants if "route_mass" in last_logs.get(n, {})},
        "bars": {
            "default_vs_hpt": {"ratio": ratio_default, "bar": 3.0, "pass": ratio_default <= 3.0},
            "exact_batched_vs_naive": {"ratio": ratio_exact, "bar": 0.6, "pass": ratio_exact <= 0.6},
        },
        "threads": torch.get_num_threads(),
        "omp_num_threads": os.environ.get("OMP_NUM_THREADS", "unset"),
        "provenance": prov,
    }
    (out / "bench_modp.json").write_text(json.dumps(result, indent=2) + "\n")
    (out / "bench_modp.md").write_text(_markdown(result))
    return result


def _markdown(r: dict) -> str:
    m = r["model"]
    med, inf = r["step_s_median"], r["infer_s_median"]
    lines = [
        "# MoDP step-cost bars (`modp-bench bench modp`)",
        "",
        f"Trunk d={m['d_model']}, {m['n_blocks']} blocks, {m['n_heads']} heads, {m['n_latents']} latents per stem "
        f"(`ModelConfig` of baselines/hpt.yaml's default size); batch {r['batch_size']} = {r['per_cell']} samples × "
        f"{r['cells']} training cells of the canonical cross-domain split (synthetic data, real per-cell dims). "
        f"P = {r['num_pairs']} policy "
        f"prototypes; the masks keep {r['mask_keep']:.1%} of the FFN weights (after `prepare`). "
        f"torch threads: {r['threads']} (OMP_NUM_THREADS={r['omp_num_threads']}). Training step = compute_loss + "
        "backward + clipping + AdamW + after_step; median over interleaved rounds.",
        "",
        "| configuration | rounds | step (s) | × HPT | inference, 1 obs (ms) |",
        "|---|---:|---:|---:|---:|",
    ]
    names = {
        "hpt": "HPT",
        "modp_default": f"MoDP default (top-{r['default_route_topk']})",
        "modp_topk1": "MoDP top-1",
        "modp_topk4": "MoDP top-4",
        "modp_exact_batched": "MoDP exact, batched (one trunk call)",
        "modp_exact_naive": f"MoDP exact, naive ({r['num_pairs']} forwards per cell)",
    }
    for key, label in names.items():
        inf_ms = f"{inf[key] * 1e3:.1f}" if key in inf else "—"
        lines.append(f"| {label} | {r['rounds'][key]} | {med[key]:.3f} | {med[key] / med['hpt']:.2f} | {inf_ms} |")
    b1, b2 = r["bars"]["default_vs_hpt"], r["bars"]["exact_batched_vs_naive"]
    mass = ", ".join(f"{k}: {v:.3f}" for k, v in r["route_mass"].items() if v is not None)
    lines += [
        "",
        "## Bars",
        "",
        f"- default MoDP step / HPT step = **{b1['ratio']:.2f}** (bar ≤ {b1['bar']}): "
        f"**{'pass' if b1['pass'] else 'FAIL'}**",
        f"- exact batched / naive loop = **{b2['ratio']:.2f}** (bar ≤ {b2['bar']}): "
        f"**{'pass' if b2['pass'] else 'FAIL'}**",
        f"- mixture mass covered by the kept pairs (last step, mean over samples): {mass or 'n/a'}",
        "",
        "Timings depend on the machine and its load (this one is shared); the ratios, measured in one process "
        "with interleaved rounds, are what the bars are about. Raw per-round times: bench_modp.json.",
    ]
    st = r["mask_study"]
    lines += [
        "",
        "## What `prepare` gives (PPD masks, Eq. 9; AEPD after its warm-up)",
        "",
        f"π_base = HPT trained {r['pretrain_steps']} steps on the synthetic data (final loss "
        f"{r['pretrain_final_loss']:.4f}); defaults of baselines/modp.yaml except γ. Keep = share of FFN weights the "
        "masks keep (mean over pairs and matrices); Jaccard = mean overlap of two pairs' kept sets; losses = "
        "imitation loss of π_base and of the freshly masked mixture on one batch.",
        "",
        "| γ | keep | Jaccard | π_base loss | initial MoDP loss | initial route mass |",
        "|---:|---:|---:|---:|---:|---:|",
    ]
    for gamma, row in st["per_gamma"].items():
        lines.append(
            f"| {gamma} | {row['mask_keep']:.1%} | {row['mask_jaccard']:.3f} | {row['base_loss']:.4f} | "
            f"{row['initial_loss']:.4f} | {row.get('initial_route_mass', float('nan')):.3f} |"
        )
    xv, dg = st["x_variance"], st["diagnostics"]
    lines += [
        "",
        f"Interaction embedding x (mean of the stem tokens), mean per-dimension variance: between agents "
        f"{xv['between_agents']:.4f}, between envs {xv['between_envs']:.4f}, within cells {xv['within_cells']:.4f}.",
        f"AEPD after the warm-up (argmax prototypes vs the true labels): agent NMI {dg['agent_purity']['nmi']:.3f} "
        f"(purity {dg['agent_purity']['purity']:.3f}), env NMI {dg['env_purity']['nmi']:.3f} "
        f"(purity {dg['env_purity']['purity']:.3f}); leakage: agent prototypes vs env NMI "
        f"{dg['leakage']['agent_prototypes_vs_env_nmi']:.3f}, env prototypes vs agent NMI "
        f"{dg['leakage']['env_prototypes_vs_agent_nmi']:.3f}.",
    ]
    return "\n".join(lines) + "\n" + provenance.markdown_footer(r["provenance"])


if __name__ == "__main__":  # pragma: no cover - `python -m modp_bench.bench.modp [steps]`
    import sys

    bench_modp(int(sys.argv[1]) if len(sys.argv) > 1 else 20)
