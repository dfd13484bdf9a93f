"""``modp-bench bench routing``: does MoDP's default top-k routing match the exact mixture (Eq. 10)?

The bar it checks: on one group, the success of the default top-k routing (``route_topk: 2``, the k heaviest
of the K_α·K_ε pairs per sample, weights renormalised) lies within the 95% interval of the exact mixture's
(``route_topk: 0``, all pairs). Training with exact routing costs ~28× an HPT step (results/bench_modp.md), so
the bar is measured at *evaluation* time: one trained MoDP run folder, its checkpoint loaded once, evaluated
twice through the real harness (:func:`modp_bench.evaluate.evaluate`, :class:`~modp_bench.evaluate.PolicyActor`)
on the same held-out cells, evaluation seeds, ``stop_at_success`` and ``parallel_envs`` as the run — once with
the trained ``route_topk`` and once with ``route_topk = 0``. Nothing else of the model changes (the same module;
only its config's ``route_topk`` is swapped, :func:`routing`).

Verdict (:data:`RULE`): pool every episode of every held-out cell per mode (k successes out of n); the bar passes
when each mode's ``success_once`` rate lies inside the other's 95% Wilson interval
(:func:`modp_bench.stats.wilson_interval`). With equal episodes per cell the pooled rate is the Avg over cells.

Also reported: per-cell Wilson intervals, ``success_at_end``, each mode's evaluation wall time, the mean share of
the exact mixture the top-k pairs cover (``route_mass``, over every evaluation input of each mode), and the mean
absolute difference between the two routings' first actions on the same inputs (normalised units).

The run folder is only read. Progress of an interrupted bench lives in ``<out>/bench_routing.partial.json``
(per finished cell and mode, keyed by the checkpoint's sha256 and the evaluation settings); a rerun resumes from
it and it is deleted once the result files are written.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import torch
import yaml
from rich.console import Console
from rich.table import Table

from .. import provenance
from ..errors import BenchError

MD = "bench_routing.md"
JSON = "bench_routing.json"
PARTIAL = "bench_routing.partial.json"
RULE = (
    "pool all episodes of all held-out cells per mode (k successes of n episodes, success_once); PASS iff the "
    "top-k rate k_t/n lies inside the exact mode's 95% Wilson interval of (k_e, n) AND the exact rate k_e/n lies "
    "inside the top-k mode's 95% Wilson interval of (k_t, n) (bounds inclusive)"
)
MODES = ("topk", "exact")


# -- loading a MoDP run folder ----------------------------------------------------------------------------------
def _read_yaml(path: Path) -> dict[str, Any]:
    try:
        raw = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise BenchError(f"unreadable YAML ({exc.__class__.__name__})", path) from None
    if not isinstance(raw, dict):
        raise BenchError("not a resolved run config (expected a mapping)", path)
    return raw


def load_modp_run(run_dir: Path, device: torch.device | str = "cpu") -> dict[str, Any]:
    """Rebuild a trained MoDP policy and its normalisers from a run folder (docs/architecture.md, "Run folders").

    The checkpoint (``torch.load(weights_only=True)``) holds MoDP's whole state, its own trained copy of π_base
    included (MoDP trains π_base's weights), so the policy is rebuilt from the architecture stored with it
    (``extra.model`` / ``extra.dims``) and *not* from the HPT run, whose weights MoDP started from but changed.
    Returns ``{"policy", "normalizers", "config", "metrics", "modp", "checkpoint_sha256"}``; every problem is a
    one-line :class:`BenchError` naming the file and field.
    """
    from ..checkpoint import CHECKPOINT, CHECKPOINT_FORMAT, load_checkpoint
    from ..data.normalize import Normalizers
    from ..models.modp import MoDPConfig, MoDPPolicy
    from ..policies import build_policy_model
    from ..run_folder import CONFIG, METRICS

    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise BenchError("run folder not found", run_dir, "--run")
    cfg_path = run_dir / CONFIG
    if not cfg_path.exists():
        raise BenchError(
            "not a run folder (no config.yaml; expected results/runs/<protocol>/<group>/<method>/seed<k>)",
            cfg_path,
            "--run",
        )
    cfg = _read_yaml(cfg_path)
    if cfg.get("suite", "grid") != "grid":
        raise BenchError(f"a {cfg.get('suite')!r} run; the routing bench evaluates grid runs", cfg_path, "suite")
    if not _routes(cfg.get("policy")):
        raise BenchError(
            f"not a MoDP run (policy {cfg.get('policy')!r}); pass a --method modp run folder", cfg_path, "policy"
        )
    modp_cfg = MoDPConfig.from_dict(cfg.get("modp"), str(cfg_path))
    if not modp_cfg.policy_prototypes:
        raise BenchError(
            "no policy prototypes in this run: there is no routing to compare", cfg_path, "modp.policy_prototypes"
        )
    if modp_cfg.route_topk == 0:
        raise BenchError(
            "this run already routes exactly (route_topk 0): nothing to compare", cfg_path, "modp.route_topk"
        )
    for key in ("eval", "eval_cells", "grid"):
        if key not in cfg:
            raise BenchError("missing from the resolved config", cfg_path, key)

    metrics_path = run_dir / METRICS
    try:
        metrics = json.loads(metrics_path.read_text())
    except FileNotFoundError:
        raise BenchError("run not finished (no metrics.json); finish it with modp-bench run", metrics_path) from None
    except json.JSONDecodeError as exc:
        raise BenchError(f"unreadable JSON ({exc.msg})", metrics_path) from None
    if not isinstance(metrics, dict) or metrics.get("complete") is not True:
        raise BenchError("run not finished; finish it with modp-bench run", metrics_path, "complete")

    ckpt_path = run_dir / CHECKPOINT
    try:
        ckpt = load_checkpoint(ckpt_path, device)
    except BenchError as exc:  # torch's unpickling messages span several lines
        raise BenchError(exc.message.splitlines()[0].rstrip(" (.:"), exc.file, exc.field) from None
    if ckpt.get("format") != CHECKPOINT_FORMAT:
        raise BenchError(f"not a modp-bench training checkpoint ({ckpt.get('format')!r})", ckpt_path, "format")
    extra = ckpt.get("extra") or {}
    if not _routes(extra.get("policy")):
        raise BenchError(f"not a MoDP checkpoint (policy {extra.get('policy')!r})", ckpt_path, "extra.policy")
    steps = int(cfg.get("train", {}).get("steps", 0))
    if int(ckpt.get("step", -1)) < steps:
        raise BenchError(f"checkpoint at step {ckpt.get('step')} of {steps}", ckpt_path, "step")
    try:
        base = build_policy_model("hpt", extra["model"], tuple(extra["dims"]), extra.get("sharing"), ckpt_path)
        policy = MoDPPolicy.from_base(base, modp_cfg)
        policy.load_state_dict(ckpt["model"])
        normalizers = Normalizers.from_state_dict(ckpt["normalizers"])
    except KeyError as exc:
        raise BenchError("missing from the checkpoint", ckpt_path, str(exc.args[0])) from None
    except RuntimeError as exc:
        raise BenchError(
            f"does not match config.yaml's MoDP ({str(exc).splitlines()[0]})", ckpt_path, "model"
        ) from None
    return {
        "policy": policy.to(device).eval(),
        "normalizers": normalizers,
        "config": cfg,
        "metrics": metrics,
        "modp": modp_cfg,
        "checkpoint_sha256": _sha256(ckpt_path),
    }


def _sha256(path: Path) -> str:
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


@contextlib.contextmanager
def routing(policy: torch.nn.Module, topk: int) -> Iterator[torch.nn.Module]:
    """The same MoDP module with ``route_topk = topk`` (validated; 0 = exact mixture) inside the block."""
    from ..models.modp import MoDPConfig

    saved = policy.cfg
    policy.cfg = MoDPConfig.from_dict({**saved.to_dict(), "route_topk": int(topk)})
    try:
        yield policy
    finally:
        policy.cfg = saved


# -- measurement --------------------------------------------------------------------------------------------------
def _wilson(k: int, n: int) -> list[float]:
    from ..stats import wilson_interval

    return [round(x, 4) for x in wilson_interval(k, n)]


def verdict(topk: tuple[int, int], exact: tuple[int, int]) -> dict[str, Any]:
    """:data:`RULE` on ``(successes, episodes)`` of the two modes, pooled over cells."""
    from ..stats import wilson_interval

    (kt, nt), (ke, ne) = topk, exact
    pt, pe = kt / nt, ke / ne
    lt, ht = wilson_interval(kt, nt)
    le, he = wilson_interval(ke, ne)
    topk_in_exact = le <= pt <= he
    exact_in_topk = lt <= pe <= ht
    return {
        "rule": RULE,
        "metric": "success_once",
        "topk": {"successes": kt, "episodes": nt, "rate": pt, "wilson95": [lt, ht]},
        "exact": {"successes": ke, "episodes": ne, "rate": pe, "wilson95": [le, he]},
        "topk_rate_in_exact_interval": topk_in_exact,
        "exact_rate_in_topk_interval": exact_in_topk,
        "pass": bool(topk_in_exact and exact_in_topk),
        # both 0 (or both all): the bar passes but says nothing about routing
        "degenerate": (kt == 0 and ke == 0) or (kt == nt and ke == ne),
    }


def _cell_inputs(record: list) -> tuple[torch.Tensor, torch.Tensor]:
    return torch.cat([a for _, _, a, _ in record]), torch.cat([e for _, _, _, e in record])


@torch.inference_mode()
def _route_mass(policy: torch.nn.Module, topk: int, agent: str, env: str, a: torch.Tensor, e: torch.Tensor) -> dict:
    """Share of the exact mixture (Eq. 10 weights) the top-k pairs cover, over the inputs ``a``, ``e``."""
    with routing(policy, topk):
        d = policy.diagnostics([(agent, env, a, e)])
    return {"mean": round(d["route_mass_mean"], 4), "min": round(d["route_mass_min"], 4), "inputs": int(a.shape[0])}


@torch.inference_mode()
def _action_gap(policy: torch.nn.Module, topk: int, agent: str, env: str, a: torch.Tensor, e: torch.Tensor) -> dict:
    """Mean |first action (top-k) − first action (exact)| in normalised [-1, 1] units, on the same inputs."""
    outs = []
    for k in (topk, 0):
        with routing(policy, k):
            outs.append(
                torch.cat([policy(x, y, agent, env)[:, 0] for x, y in zip(a.split(512), e.split(512), strict=True)])
            )
    gap = (outs[0] - outs[1]).abs()
    return {
        "mean_abs": round(float(gap.mean()), 5),
        "max_abs": round(float(gap.max()), 5),
        "mean_abs_exact_action": round(float(outs[1].abs().mean()), 5),
    }


def bench_routing(
    run_dir: Path,
    episodes: int,
    out: Path,
    grid_path: Path | None = None,
    console: Console | None = None,
    progress: bool = True,
) -> Path:
    """Evaluate a trained MoDP run with its trained top-k routing and with the exact mixture; write the bar."""
    from ..evaluate import PolicyActor, evaluate
    from ..grid.config import DEFAULT_GRID, cell_key, load_grid
    from ..interface import get_interface
    from ..pipeline import resolve_device

    console = console or Console()
    if episodes <= 0:
        raise BenchError("must be positive", None, "--episodes")
    device = resolve_device("auto")
    run_dir = Path(run_dir)
    loaded = load_modp_run(run_dir, device)
    policy, normalizers, cfg, metrics = loaded["policy"], loaded["normalizers"], loaded["config"], loaded["metrics"]
    k_trained = loaded["modp"].route_topk
    grid_file = Path(grid_path) if grid_path is not None else DEFAULT_GRID
    grid = load_grid(grid_file)
    want = str((cfg.get("grid") or {}).get("hash"))
    if grid.hash() != want:
        commit = (metrics.get("provenance") or {}).get("commit", "unknown")
        raise BenchError(
            f"the run was trained on grid hash {want}, this grid's is {grid.hash()}; pass --grid with the run's "
            f"grid YAML (modp_bench/configs/grid.yaml at the run's commit {commit})",
            grid_file,
            "grid.hash",
        )
    cells = grid.parse_cells(",".join(cfg["eval_cells"]), where=f"{run_dir / 'config.yaml'}: eval_cells")
    interface = get_interface(str(cfg.get("interface", "per-agent")), grid, str(run_dir / "config.yaml"))
    ev = cfg["eval"]
    stop, parallel = bool(ev.get("stop_at_success", False)), int(ev.get("parallel_envs", 1))
    key = {
        "run": str(run_dir.resolve()),
        "checkpoint_sha256": loaded["checkpoint_sha256"],
        "episodes": episodes,
        "stop_at_success": stop,
        "parallel_envs": parallel,
        "grid_hash": grid.hash(),
        "route_topk": k_trained,
    }
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    partial_path = out / PARTIAL
    done: dict[str, dict[str, Any]] = {m: {} for m in MODES}
    if partial_path.exists():
        try:
            saved = json.loads(partial_path.read_text())
        except json.JSONDecodeError:
            saved = {}
        if saved.get("key") == key:
            done = {m: dict(saved.get("modes", {}).get(m, {})) for m in MODES}
            n = sum(len(v) for v in done.values())
            console.print(f"resuming: {n} (mode, cell) evaluations already done ({partial_path})")

    def save() -> None:
        tmp = partial_path.with_name(partial_path.name + ".tmp")
        tmp.write_text(json.dumps({"key": key, "modes": done}, indent=1))
        os.replace(tmp, partial_path)

    console.print(
        f"[bold]routing bench[/]: {run_dir} (route_topk {k_trained} of {loaded['modp'].num_pairs} pairs vs exact), "
        f"{len(cells)} held-out cells x {episodes} episodes, parallel_envs {parallel}, stop_at_success {stop}"
    )
    topk_of = {"topk": k_trained, "exact": 0}
    for agent, env in cells:
        ck = cell_key(agent, env)
        for mode in MODES:
            if ck in done[mode]:
                continue
            console.print(f"{ck}: {'top-' + str(k_trained) if mode == 'topk' else 'exact'} routing")
            record: list = []

            def make(a: str, e: str, record: list = record) -> PolicyActor:
                try:
                    return PolicyActor(
                        policy, normalizers, a, e, device, record=record, record_cap=10**9, interface=interface
                    )
                except KeyError as exc:
                    raise BenchError(str(exc.args[0]), run_dir / "checkpoint.pt", f"cell {cell_key(a, e)}") from None

            with routing(policy, topk_of[mode]):
                res, _ = evaluate(
                    grid,
                    [(agent, env)],
                    make,
                    episodes,
                    stop_at_success=stop,
                    parallel_envs=parallel,
                    progress=progress,
                    console=console,
                )
            summary = res[ck]
            a, e = _cell_inputs(record)
            summary["route_mass"] = _route_mass(policy, k_trained, agent, env, a, e)
            if mode == "topk":  # on the inputs the trained routing saw
                summary["action_gap"] = _action_gap(policy, k_trained, agent, env, a, e)
            done[mode][ck] = summary
            save()

    result = _result(loaded, run_dir, grid, grid_file, cells, episodes, stop, parallel, k_trained, done)
    md_path, json_path = out / MD, out / JSON
    json_path.write_text(json.dumps(result, indent=1) + "\n")
    md_path.write_text(_markdown(result) + provenance.markdown_footer(result["provenance"]))
    partial_path.unlink(missing_ok=True)
    console.print(_table(result))
    v = result["verdict"]
    console.print(
        f"verdict: top-{k_trained} {v['topk']['successes']}/{v['topk']['episodes']} vs exact "
        f"{v['exact']['successes']}/{v['exact']['episodes']}: [bold]{'PASS' if v['pass'] else 'FAIL'}[/]"
        + (" (degenerate: both rates are 0 or 1)" if v["degenerate"] else "")
        + f"; wrote {md_path} and {json_path}"
    )
    return md_path


def _result(loaded, run_dir, grid, grid_file, cells, episodes, stop, parallel, k_trained, done) -> dict[str, Any]:
    from ..grid.config import cell_key
    from ..seeds import eval_seeds

    cfg, metrics = loaded["config"], loaded["metrics"]
    keys = [cell_key(*c) for c in cells]
    modes: dict[str, Any] = {}
    for mode in MODES:
        per = {}
        for ck in keys:
            s = dict(done[mode][ck])
            s["success_once_wilson95"] = _wilson(s["successes_once"], s["episodes"])
            s["success_at_end_wilson95"] = _wilson(s["successes_at_end"], s["episodes"])
            per[ck] = s
        n = sum(s["episodes"] for s in per.values())
        k_once = sum(s["successes_once"] for s in per.values())
        k_end = sum(s["successes_at_end"] for s in per.values())
        inputs = sum(s["route_mass"]["inputs"] for s in per.values())
        modes[mode] = {
            "route_topk": k_trained if mode == "topk" else 0,
            "cells": per,
            "avg": {
                "episodes": n,
                "successes_once": k_once,
                "successes_at_end": k_end,
                "success_once": k_once / n,
                "success_at_end": k_end / n,
                "success_once_wilson95": _wilson(k_once, n),
                "success_at_end_wilson95": _wilson(k_end, n),
                "route_mass_mean": round(
                    sum(s["route_mass"]["mean"] * s["route_mass"]["inputs"] for s in per.values()) / inputs, 4
                ),
            },
            "eval_s": round(sum(s["wall_s"] for s in per.values()), 2),
            "env_steps": int(sum(s["env_steps"] for s in per.values())),
        }
    gaps = [modes["topk"]["cells"][ck]["action_gap"] for ck in keys]
    w = [modes["topk"]["cells"][ck]["route_mass"]["inputs"] for ck in keys]
    modes["topk"]["avg"]["action_gap_mean_abs"] = round(
        sum(g["mean_abs"] * n for g, n in zip(gaps, w, strict=True)) / sum(w), 5
    )
    same = None
    if all(metrics.get("cells", {}).get(ck, {}).get("episodes") == episodes for ck in keys):
        same = all(
            (metrics["cells"][ck]["successes_once"], metrics["cells"][ck]["successes_at_end"])
            == (modes["topk"]["cells"][ck]["successes_once"], modes["topk"]["cells"][ck]["successes_at_end"])
            for ck in keys
        )
    seeds = list(eval_seeds(episodes))
    run_prov = metrics.get("provenance") or {}
    return {
        "bench": "routing",
        "bar": "on one group the default top-k routing matches exact routing's success within the 95% interval",
        "run": {
            "dir": str(run_dir),
            "method": cfg.get("method"),
            "protocol": cfg.get("protocol"),
            "group": cfg.get("group"),
            "seed": cfg.get("seed"),
            "profile": metrics.get("profile"),
            "train_steps": metrics.get("train_steps"),
            "commit": run_prov.get("commit"),
            "command": run_prov.get("command"),
            "grid_hash": metrics.get("grid_hash"),
            "split_hash": metrics.get("split_hash"),
            "checkpoint_sha256": loaded["checkpoint_sha256"],
            "route_topk": k_trained,
            "num_pairs": loaded["modp"].num_pairs,
            "avg_success_once": metrics.get("avg_success_once"),
        },
        "grid": {"file": str(grid_file), "hash": grid.hash()},
        "cells": keys,
        "episodes": episodes,
        "eval_seeds": [seeds[0], seeds[-1]],
        "stop_at_success": stop,
        "parallel_envs": parallel,
        "torch_threads": torch.get_num_threads(),
        "modes": modes,
        "verdict": verdict(
            (modes["topk"]["avg"]["successes_once"], modes["topk"]["avg"]["episodes"]),
            (modes["exact"]["avg"]["successes_once"], modes["exact"]["avg"]["episodes"]),
        ),
        "topk_reproduces_run_metrics": same,
        "provenance": provenance.collect(),
    }


def _fmt_rate(k: int, n: int, ci: list[float]) -> str:
    return f"{k}/{n} = {k / n:.2f} [{ci[0]:.2f}, {ci[1]:.2f}]"


def _markdown(r: dict[str, Any]) -> str:
    run, v, t, x = r["run"], r["verdict"], r["modes"]["topk"], r["modes"]["exact"]
    k = run["route_topk"]
    lines = [
        "# Top-k vs exact routing at evaluation time (`modp-bench bench routing`)",
        "",
        f"The bar: on one group the default top-k routing matches exact routing's success within the 95% "
        f"interval. Group **{run['protocol']}/{run['group']}**, one trained MoDP run: `{run['dir']}` (method "
        f"`{run['method']}`, seed {run['seed']}, profile {run['profile']}, {run['train_steps']} training steps, "
        f"trained at commit `{run['commit']}`; checkpoint sha256 `{run['checkpoint_sha256'][:16]}…`; grid "
        f"`{r['grid']['file']}` hash {r['grid']['hash']}).",
        "",
        f"The same checkpoint is evaluated twice through the real harness (`modp_bench.evaluate.evaluate`, "
        f"`PolicyActor`): with its trained routing, **top-{k}** of the {run['num_pairs']} prototype pairs, and with "
        f"the **exact** mixture over all {run['num_pairs']} pairs (Eq. 10, `route_topk: 0`, batched). Only "
        f"`route_topk` differs. Same held-out cells, {r['episodes']} episode(s) per cell with evaluation seeds "
        f"{r['eval_seeds'][0]}…{r['eval_seeds'][1]}, parallel_envs {r['parallel_envs']}, stop_at_success "
        f"{str(r['stop_at_success']).lower()} (the run's own evaluation settings); {r['torch_threads']} torch "
        f"thread(s). Rates with 95% Wilson intervals.",
        "",
        f"| cell | top-{k} success_once | exact success_once | top-{k} success_at_end | exact success_at_end "
        f"| top-{k} mass (top-{k} inputs) | top-{k} mass (exact inputs) | mean abs Δ first action |",
        "|---|---|---|---|---|---:|---:|---:|",
    ]
    for ck in r["cells"]:
        a, b = t["cells"][ck], x["cells"][ck]
        lines.append(
            f"| {ck} | {_fmt_rate(a['successes_once'], a['episodes'], a['success_once_wilson95'])} "
            f"| {_fmt_rate(b['successes_once'], b['episodes'], b['success_once_wilson95'])} "
            f"| {_fmt_rate(a['successes_at_end'], a['episodes'], a['success_at_end_wilson95'])} "
            f"| {_fmt_rate(b['successes_at_end'], b['episodes'], b['success_at_end_wilson95'])} "
            f"| {a['route_mass']['mean']:.3f} | {b['route_mass']['mean']:.3f} | {a['action_gap']['mean_abs']:.4f} |"
        )
    ta, xa = t["avg"], x["avg"]
    lines += [
        f"| **Avg (pooled)** | {_fmt_rate(ta['successes_once'], ta['episodes'], ta['success_once_wilson95'])} "
        f"| {_fmt_rate(xa['successes_once'], xa['episodes'], xa['success_once_wilson95'])} "
        f"| {_fmt_rate(ta['successes_at_end'], ta['episodes'], ta['success_at_end_wilson95'])} "
        f"| {_fmt_rate(xa['successes_at_end'], xa['episodes'], xa['success_at_end_wilson95'])} "
        f"| {ta['route_mass_mean']:.3f} | {xa['route_mass_mean']:.3f} | {ta['action_gap_mean_abs']:.4f} |",
        "",
        f"Evaluation wall time: top-{k} {t['eval_s']:.0f} s ({t['env_steps']} env steps), exact {x['eval_s']:.0f} s "
        f"({x['env_steps']} env steps); the machine is shared, so times are indicative.",
        "",
        f"*mass*: mean share of the exact mixture weights (w_α^k w_ε^l) that the top-{k} pairs cover, over every "
        f"policy input of that mode's episodes. *Δ first action*: mean |top-{k} − exact| of the first action of "
        f"the chunk (normalised [-1, 1] units) on the top-{k} episodes' inputs (mean |exact action| there: "
        + ", ".join(f"{ck} {t['cells'][ck]['action_gap']['mean_abs_exact_action']:.3f}" for ck in r["cells"])
        + ").",
        "",
        "## Verdict",
        "",
        f"Rule: {RULE}.",
        "",
        f"- top-{k}: {_fmt_rate(v['topk']['successes'], v['topk']['episodes'], v['topk']['wilson95'])}; "
        f"exact: {_fmt_rate(v['exact']['successes'], v['exact']['episodes'], v['exact']['wilson95'])}",
        f"- top-{k} rate inside the exact interval: {'yes' if v['topk_rate_in_exact_interval'] else 'no'}; exact "
        f"rate inside the top-{k} interval: {'yes' if v['exact_rate_in_topk_interval'] else 'no'}",
        f"- **{'PASS' if v['pass'] else 'FAIL'}**"
        + (
            " — degenerate: both modes are at 0 (or both at 1), so the bar holds but does not discriminate between "
            "the routings here; the action gap above is then the informative number"
            if v["degenerate"]
            else ""
        ),
    ]
    same = r["topk_reproduces_run_metrics"]
    if same is not None:
        lines.append(
            f"- the top-{k} evaluation {'reproduces' if same else 'does NOT reproduce'} the run's own "
            "metrics.json counts (same checkpoint, seeds and settings"
            + (")" if same else "; e.g. a different torch thread count or code version)")
        )
    lines += [
        "",
        "Why at evaluation time: training MoDP with the exact mixture costs ~28× an HPT step on this CPU "
        "(results/bench_modp.md), so the bar compares the two routings of one top-k-trained model; it says "
        "whether top-k loses anything against the mixture the model's weights define, not what exact training "
        "would reach (docs/method.md, DPR).",
        "",
    ]
    return "\n".join(lines)


def _table(r: dict[str, Any]) -> Table:
    k = r["run"]["route_topk"]
    table = Table(title=f"top-{k} vs exact routing - {r['run']['protocol']}/{r['run']['group']}")
    for col in ("cell", f"top-{k} once", "exact once", f"top-{k} mass", "Δ action"):
        table.add_column(col, justify="left" if col == "cell" else "right")
    t, x = r["modes"]["topk"], r["modes"]["exact"]
    for ck in r["cells"]:
        a, b = t["cells"][ck], x["cells"][ck]
        table.add_row(
            ck,
            f"{a['successes_once']}/{a['episodes']}",
            f"{b['successes_once']}/{b['episodes']}",
            f"{a['route_mass']['mean']:.3f}",
            f"{a['action_gap']['mean_abs']:.4f}",
        )
    table.add_section()
    table.add_row(
        "pooled",
        f"{t['avg']['successes_once']}/{t['avg']['episodes']}",
        f"{x['avg']['successes_once']}/{x['avg']['episodes']}",
        f"{t['avg']['route_mass_mean']:.3f}",
        f"{t['avg']['action_gap_mean_abs']:.4f}",
    )
    return table


def _routes(policy: object) -> bool:
    """Whether ``policy`` is a MoDP policy: registered with MoDP's ``modp:`` section (its routing settings)."""
    from ..models.modp import MoDPConfig
    from ..policies import get_policy_spec

    try:
        return MoDPConfig in get_policy_spec(str(policy)).sections.values()
    except BenchError:
        return False
