"""``modp-bench run``: resolve a method's config, train it on a split's training cells, evaluate it on the
held-out cells, write the run folder (docs/architecture.md, "Run folders"). The grid suite's adapter over
:mod:`modp_bench.pipeline`: splits, ManiSkill cells and the lockstep harness.

``results/runs/<protocol>/<group>/<method>/seed<k>/`` holds ``config.yaml`` (the resolved config, written
first), ``train_log.csv``, ``checkpoint.pt``, ``eval_cells.json`` (cells evaluated so far) and, last,
``metrics.json`` with ``"complete": true``. A complete run is reported and skipped; a partial one resumes
(training from its checkpoint, evaluation from its last finished cell). A folder holding a different config is
an error: nothing is overwritten.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from rich.console import Console

from .data.normalize import Normalizers
from .data.store import cell_fingerprints
from .errors import BenchError
from .grid.config import Grid, cell_key, load_grid
from .methods import check_config, resolve_method
from .pipeline import base_run, check_init, done_line, metrics_tail, resolve_device, train_policy
from .run_folder import METRICS, check_run_dir, reuse_training, write_config, write_metrics

Cell = tuple[str, str]
DEFAULT_RUNS = Path("results/runs")
DEFAULT_DEMOS = Path("data/demos")


# -- small helpers --------------------------------------------------------------------------------------------
def run_dir_of(out: Path, protocol: str, group: str, method: str, seed: int) -> Path:
    return Path(out) / protocol / group / method / f"seed{seed}"


def parse_eval_cells(text: str, test: list[Cell], grid: Grid, file: Path) -> list[Cell]:
    """``eval.cells``: ``all`` or a comma list of the split's test cells."""
    if str(text).strip() in ("all", "*", ""):
        return list(test)
    cells = grid.parse_cells(str(text), where="--set eval.cells")
    extra = [cell_key(*c) for c in cells if c not in test]
    if extra:
        known = ", ".join(cell_key(*c) for c in test)
        raise BenchError(f"{', '.join(extra)} not held out by this split (test cells: {known})", file, "eval.cells")
    return cells


# -- demonstrations ---------------------------------------------------------------------------------------------
def training_cells(cfg: dict[str, Any], split: Any) -> list[Cell]:
    return list(split.train) + (list(split.test) if cfg.get("train_on_test") else [])


def check_demos(demos: Path, cells: list[Cell], grid: Grid, grid_path: Path | None = None) -> None:
    """All cells without demonstrations at once, with the collect command to run, then every cell's metadata
    (truncated, foreign or not UTF-8: one line naming the file) -- before anything is written."""
    from .data.store import cell_paths, read_cell_meta

    missing = [c for c in cells if not cell_paths(demos, *c).h5.exists()]
    if missing:
        keys = ",".join(cell_key(*c) for c in missing)
        cmd = f"modp-bench collect --cells {keys} --out {demos}" + (f" --grid {grid_path}" if grid_path else "")
        raise BenchError(
            f"no demonstrations for {len(missing)} cell(s) ({keys}); collect them first: {cmd}", demos, "--demos"
        )
    for a, e in cells:
        read_cell_meta(demos, a, e, grid)


def load_demos(
    demos: Path, cells: list[Cell], grid: Grid, grid_path: Path | None = None, interface: Any = None
) -> dict[Cell, list]:
    """Episodes of every cell (:func:`modp_bench.data.store.load_cell_episodes`, checked against ``grid``), the
    observations split by ``interface``."""
    check_demos(demos, cells, grid, grid_path)
    from .data.store import load_cell_episodes

    return {c: load_cell_episodes(demos, c[0], c[1], grid, interface) for c in cells}


# -- policies -------------------------------------------------------------------------------------------------
def policy_actor_factory(
    policy: torch.nn.Module,
    normalizers: Normalizers,
    device: torch.device,
    record: list | None = None,
    interface: Any = None,
    chunk_execution: str = "first",
    ensemble_decay: float = 0.01,
):
    """Actors for :func:`evaluate`; with ``record``, each appends the normalised inputs it sees (capped)."""
    from .evaluate import PolicyActor

    def make(agent: str, env: str):
        try:
            return PolicyActor(
                policy,
                normalizers,
                agent,
                env,
                device,
                record=record,
                interface=interface,
                chunk_execution=chunk_execution,
                ensemble_decay=ensemble_decay,
            )
        except KeyError as exc:
            raise BenchError(str(exc.args[0]), None, f"cell {cell_key(agent, env)}") from None

    return make


def expert_actor_factory(grid: Grid):
    from .experts import expert_for

    def make(agent: str, env: str):
        return expert_for(grid, agent, env)

    return make


# -- the command ------------------------------------------------------------------------------------------------
def run_cmd(
    method: str,
    group: str,
    suite: str = "grid",
    protocol: str = "canonical",
    seed: int = 0,
    profile: str = "quick",
    steps: int | None = None,
    episodes: int | None = None,
    out: Path | None = None,
    demos: Path | None = None,
    splits_dir: Path = Path("splits"),
    init: Path | None = None,
    freeze_trunk: bool = False,
    overrides: dict[str, str] | None = None,
    device: str = "auto",
    grid_path: Path | None = None,
    console: Console | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Train ``method`` on the split's training cells and evaluate it; returns the metrics dict (the grid suite;
    ``modp-bench run --suite metaworld`` goes to :func:`modp_bench.metaworld_suite.run.run_metaworld`)."""
    if suite != "grid":
        raise BenchError(f"unknown suite {suite!r} (known: grid, metaworld)", None, "--suite")
    from .splits import load_split, normalize_group, normalize_protocol, split_path

    console = console or Console()
    group = normalize_group(group)
    protocol = normalize_protocol(protocol)
    if seed < 0:
        raise BenchError("must be non-negative", None, "--seed")
    cfg, method_file = resolve_method(method, profile, steps, episodes, overrides)
    grid = load_grid(grid_path)
    split = load_split(split_path(splits_dir, protocol, group), grid)

    ev = check_config(cfg, method_file)  # every section, before anything is written or trained
    interface = None
    if cfg["policy"] != "expert":
        from .interface import get_interface

        interface = get_interface(str(cfg.get("interface", "per-agent")), grid, str(method_file))
        for a, e in training_cells(cfg, split) + list(split.test):
            interface.agent_key(a), interface.env_key(e)  # an agent family or env the interface lacks: BenchError
    eval_cells = parse_eval_cells(ev.cells, list(split.test), grid, method_file)
    dev = resolve_device(device)
    check_init(init)
    demos = Path(demos) if demos is not None else DEFAULT_DEMOS
    out = Path(out) if out is not None else DEFAULT_RUNS

    cfg.update(
        suite="grid",
        protocol=protocol,
        group=group,
        seed=int(seed),
        init=str(init) if init is not None else None,
        freeze_trunk=bool(freeze_trunk),
        grid={"name": grid.name, "hash": grid.hash()},
        split={
            "hash": split.split_hash(),
            "train": [cell_key(*c) for c in split.train],
            "test": [cell_key(*c) for c in split.test],
        },
        eval_cells=[cell_key(*c) for c in eval_cells],
        demos=str(demos),
        device=str(dev),
    )
    if "train" in cfg:
        cfg["train"]["seed"] = int(seed)
    run_dir = run_dir_of(out, protocol, group, method, seed)
    done = check_run_dir(run_dir, cfg, console)
    if done is not None:
        return done
    if cfg["policy"] != "expert":
        check_demos(demos, training_cells(cfg, split), grid, grid_path)
    write_config(run_dir, cfg, method_file)
    console.print(f"[bold]{method}[/] on {protocol}/{group} seed {seed}: {run_dir}")
    for w in split.warnings:
        console.print(f"[yellow]split warning:[/] {w}")

    policy_kind = cfg["policy"]
    record: list | None = None
    train_info: dict[str, Any] = {"train_s": 0.0, "samples_per_s": 0.0, "final": {}, "resumed_from": None}
    if policy_kind == "expert":
        make_actor = expert_actor_factory(grid)
        train_steps = 0
    else:
        base_args = {
            "steps": steps,
            "overrides": overrides,
            "init": init,
            "freeze_trunk": freeze_trunk,
            "splits_dir": splits_dir,
            "grid_path": grid_path,
        }
        policy, normalizers, train_info = _train_policy(
            cfg, method_file, split, grid, demos, run_dir, dev, out, console, progress, base_args, interface
        )
        record = [] if hasattr(policy, "diagnostics") else None
        make_actor = policy_actor_factory(
            policy, normalizers, dev, record, interface, ev.chunk_execution, ev.ensemble_decay
        )
        train_steps = int(cfg["train"]["steps"])

    from .evaluate import evaluate, results_table

    cells, eval_s = evaluate(
        grid,
        eval_cells,
        make_actor,
        ev.episodes,
        stop_at_success=ev.stop_at_success,
        parallel_envs=ev.parallel_envs,
        run_dir=run_dir,
        progress=progress,
        console=console,
        seed_set=ev.seeds,
    )
    metrics = _metrics(cfg, split, grid, profile, train_steps, cells, train_info, eval_s)
    if record:
        metrics["diagnostics"] = _prototype_diagnostics(policy, record)
    write_metrics(run_dir, metrics)
    if "diagnostics" in metrics:
        from .diagnostics import heatmap_from_metrics

        png = heatmap_from_metrics(run_dir / METRICS)
        d = metrics["diagnostics"]
        console.print(
            f"prototypes over {d['samples']} evaluation inputs ({', '.join(d['cells'])}): agent NMI "
            f"{d['agent_purity']['nmi']:.2f}, env NMI {d['env_purity']['nmi']:.2f}; heatmap {png}"
        )
    console.print(results_table(f"{method} - {protocol}/{group} - seed {seed}", metrics["cells"]))
    console.print(done_line(train_info, eval_s, run_dir / METRICS, metrics["timing"]))
    return metrics


def _train_policy(
    cfg: dict[str, Any],
    method_file: Path,
    split: Any,
    grid: Grid,
    demos: Path,
    run_dir: Path,
    dev: torch.device,
    out: Path,
    console: Console,
    progress: bool,
    base_args: dict[str, Any],
    interface: Any = None,
) -> tuple[torch.nn.Module, Normalizers, dict[str, Any]]:
    """The split's training cells through :func:`modp_bench.pipeline.train_policy`, on the base run where the
    method names one."""
    episodes = load_demos(demos, training_cells(cfg, split), grid, base_args["grid_path"], interface)
    base = _base_run(cfg, demos, out, console, progress, base_args) if cfg.get("base_method") else None
    sibling = reuse_training(run_dir, cfg, console, cell_fingerprints(episodes))
    policy, normalizers, info = train_policy(
        cfg, method_file, episodes, base, run_dir, dev, console, progress, interface
    )
    if sibling is not None:  # this run did not train: its cost is its evaluation (the sibling's metrics hold the rest)
        info.update(train_s=0.0, samples_per_s=0.0, trained_in=sibling.relative_to(out).as_posix())
    return policy, normalizers, info


def _base_run(
    cfg: dict[str, Any],
    demos: Path,
    out: Path,
    console: Console,
    progress: bool,
    base_args: dict[str, Any],
) -> tuple[torch.nn.Module, Normalizers]:
    """π_base: the ``base_method`` run of the same protocol / group / seed (run first if not complete).

    The base run gets the same ``--steps``, ``--init``, ``--freeze-trunk`` and the ``--set`` overrides that are
    not MoDP's own (``modp.*``), so ``modp-bench run --method hpt`` with those options finds it complete."""
    base_dir = run_dir_of(out, cfg["protocol"], cfg["group"], str(cfg["base_method"]), int(cfg["seed"]))

    def run_missing() -> None:
        run_cmd(
            method=str(cfg["base_method"]),
            group=cfg["group"],
            protocol=cfg["protocol"],
            seed=int(cfg["seed"]),
            profile=cfg["profile"],
            episodes=int(cfg["eval"]["episodes"]),
            steps=base_args["steps"],
            out=out,
            demos=demos,
            init=base_args["init"],
            freeze_trunk=base_args["freeze_trunk"],
            overrides={k: v for k, v in (base_args["overrides"] or {}).items() if not k.startswith("modp.")},
            device=cfg["device"],
            splits_dir=base_args["splits_dir"],
            grid_path=base_args["grid_path"],
            console=console,
            progress=progress,
        )

    return base_run(cfg, base_dir, run_missing, console)


def _prototype_diagnostics(policy: torch.nn.Module, record: list) -> dict[str, Any]:
    """``policy.diagnostics`` over the inputs recorded during evaluation, in batches of one cell each.

    Cells whose evaluation was resumed from ``eval_partial.json`` were not rerun and so contribute nothing;
    ``cells`` lists those that did."""
    by_cell: dict[tuple[str, str], list] = {}
    for agent, env, a, e in record:
        by_cell.setdefault((agent, env), []).append((a, e))
    batches = [
        (agent, env, torch.cat([a for a, _ in parts]), torch.cat([e for _, e in parts]))
        for (agent, env), parts in sorted(by_cell.items())
    ]
    with torch.inference_mode():
        diag = policy.diagnostics(batches)
    diag["cells"] = [cell_key(agent, env) for agent, env in sorted(by_cell)]
    diag["source"] = "evaluation inputs of the held-out cells (first 2000 per cell)"
    return diag


def _metrics(
    cfg: dict[str, Any],
    split: Any,
    grid: Grid,
    profile: str,
    train_steps: int,
    cells: dict[str, dict[str, Any]],
    train_info: dict[str, Any],
    eval_s: float,
) -> dict[str, Any]:
    from .evaluate import averages

    env_steps = sum(int(c.get("env_steps", 0)) for c in cells.values())
    return {
        "suite": "grid",
        "method": cfg["method"],
        "group": cfg["group"],
        "protocol": cfg["protocol"],
        "seed": cfg["seed"],
        "grid_hash": grid.hash(),
        "split_hash": split.split_hash(),
        "profile": profile,
        "interface": cfg.get("interface"),
        "eval_seeds": str(cfg.get("eval", {}).get("seeds", "evaluation")),
        "train_steps": train_steps,
        **metrics_tail(cells, averages(cells), train_info, eval_s, env_steps),
    }
