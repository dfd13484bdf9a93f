"""The grid suite of ``modp-bench run`` (:class:`GridSuite`, an adapter for :func:`modp_bench.pipeline.run`):
a method trained on a split's training cells and evaluated on its held-out cells, in lockstep ManiSkill envs.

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

from .config import RunConfig
from .data.normalize import Normalizers
from .data.store import cell_fingerprints
from .errors import BenchError
from .grid.config import Grid, cell_key, check_sim_backend, load_grid
from .methods import check_config, resolve_method
from .pipeline import RunPlan, RunRequest, check_init, metrics_tail, resolve_device
from .run_folder import reuse_training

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


# -- the suite --------------------------------------------------------------------------------------------------
class GridSuite:
    """The 5x5 ManiSkill grid as a :class:`~modp_bench.pipeline.Suite`: a split's training cells, its held-out
    cells evaluated in lockstep."""

    name = "grid"
    unit = "training cells"
    default_runs = DEFAULT_RUNS

    def resolve(self, request: RunRequest) -> tuple[RunConfig, Path]:
        cfg, method_file = resolve_method(
            request.method, request.profile, request.steps, request.episodes, request.overrides
        )
        return check_config(cfg, method_file), method_file

    def run_dir(self, request: RunRequest) -> Path:
        from .splits import normalize_group, normalize_protocol

        out = Path(request.out) if request.out is not None else DEFAULT_RUNS
        group, protocol = normalize_group(request.group), normalize_protocol(request.protocol)
        return run_dir_of(out, protocol, group, request.method, int(request.seed))

    def plan(self, request: RunRequest, cfg: RunConfig, method_file: Path) -> RunPlan:
        from .splits import load_split, normalize_group, normalize_protocol, split_path

        group, protocol = normalize_group(request.group), normalize_protocol(request.protocol)
        grid = load_grid(request.grid_path)
        check_sim_backend(grid)
        split = load_split(split_path(request.splits_dir, protocol, group), grid)
        interface = None
        train_cells = list(split.train) + (list(split.test) if cfg.train_on_test else [])
        if cfg.spec.trains:
            from .interface import get_interface

            interface = get_interface(str(cfg.interface or "per-agent"), grid, str(method_file))
            for a, e in train_cells + list(split.test):
                interface.agent_key(a), interface.env_key(e)  # an agent family or env the interface lacks
        eval_cells = parse_eval_cells(cfg.eval.cells, list(split.test), grid, method_file)
        dev = resolve_device(request.device)
        init_digest = check_init(request.init)
        demos = Path(request.demos) if request.demos is not None else DEFAULT_DEMOS
        cfg = cfg.with_run(
            protocol=protocol,
            group=group,
            seed=int(request.seed),
            init=str(request.init) if request.init is not None else None,
            freeze_trunk=bool(request.freeze_trunk),
            **({"init_digest": init_digest} if init_digest else {}),
            grid={"name": grid.name, "hash": grid.hash()},
            split={
                "hash": split.split_hash(),
                "train": [cell_key(*c) for c in split.train],
                "test": [cell_key(*c) for c in split.test],
            },
            eval_cells=[cell_key(*c) for c in eval_cells],
            demos=str(demos),
            device=str(dev),
            suite="grid",
        )
        plan = RunPlan(
            cfg=cfg,
            method_file=method_file,
            run_dir=self.run_dir(request),
            train_cells=train_cells if cfg.spec.trains else [],
            eval_cells=eval_cells,
            device=dev,
            title=f"{protocol}/{group} - seed {request.seed}",
            world=grid,
            interface=interface,
            extra={"split": split, "grid_path": request.grid_path, "warnings": list(split.warnings)},
        )
        if cfg.spec.trains:
            check_demos(demos, plan.train_cells, grid, request.grid_path)
        return plan

    def load_episodes(self, plan: RunPlan) -> dict[Cell, list]:
        return load_demos(
            Path(str(plan.cfg.demos)), plan.train_cells, plan.world, plan.extra["grid_path"], plan.interface
        )

    def check_base(self, plan: RunPlan, base_dir: Path) -> None:
        return None

    def before_training(self, plan: RunPlan, episodes: dict, console: Console) -> dict[str, Any]:
        sibling = reuse_training(plan.run_dir, plan.cfg.to_dict(), console, cell_fingerprints(episodes))
        if sibling is None:
            return {}
        # this run did not train: its cost is its evaluation (the sibling's metrics hold the rest)
        runs_root = plan.run_dir.parent.parent.parent.parent
        return {"train_s": 0.0, "samples_per_s": 0.0, "trained_in": sibling.relative_to(runs_root).as_posix()}

    def on_log(self, plan: RunPlan):
        return None

    def actors(self, plan: RunPlan, policy: torch.nn.Module, normalizers: Normalizers, record: list | None):
        ev = plan.cfg.eval
        return policy_actor_factory(
            policy, normalizers, plan.device, record, plan.interface, ev.chunk_execution, ev.ensemble_decay
        )

    def load_eval_episodes(self, plan: RunPlan) -> dict[Cell, list]:
        from .data.store import cell_paths

        demos = Path(str(plan.cfg.demos))
        have = [c for c in plan.eval_cells if cell_paths(demos, *c).h5.exists()]
        return load_demos(demos, have, plan.world, plan.extra["grid_path"], plan.interface) if have else {}

    def evaluate(self, plan: RunPlan, make_actor, console: Console, progress: bool, partial: str | None = None):
        from .evaluate import EVAL_PARTIAL, evaluate

        ev = plan.cfg.eval
        return evaluate(
            plan.world,
            plan.eval_cells,
            make_actor,
            ev.episodes,
            stop_at_success=ev.stop_at_success,
            parallel_envs=ev.parallel_envs,
            run_dir=plan.run_dir,
            progress=progress,
            console=console,
            seed_set=ev.seeds,
            partial=partial or EVAL_PARTIAL,
        )

    def metrics(self, plan: RunPlan, cells: dict, train_info: dict[str, Any], eval_s: float) -> dict[str, Any]:
        from .evaluate import averages

        cfg = plan.cfg
        env_steps = sum(int(c.get("env_steps", 0)) for c in cells.values())
        return {
            "suite": "grid",
            "method": cfg.method,
            "group": cfg.record["group"],
            "protocol": cfg.record["protocol"],
            "seed": cfg.seed,
            "grid_hash": plan.world.hash(),
            "split_hash": plan.extra["split"].split_hash(),
            "profile": cfg.profile,
            "interface": cfg.interface,
            "eval_seeds": str(cfg.eval.seeds),
            "train_steps": int(cfg.train.steps) if cfg.train is not None else 0,
            **metrics_tail(cells, averages(cells), train_info, eval_s, env_steps),
        }

    def print_results(self, console: Console, title: str, cells: dict) -> None:
        from .evaluate import results_table

        console.print(results_table(title, cells))

    def collect(
        self, *, cells: str, episodes: int | None, workers: int, out: Path | None, grid_path: Path | None, **_: Any
    ) -> None:
        """``modp-bench collect``: scripted demonstrations of the grid's cells."""
        from .data.collect import collect_cmd

        collect_cmd(cells=cells, episodes=episodes, workers=workers, out=out, grid_path=grid_path)

    def report(self, runs: Path | None, out: Path | None) -> None:
        """``modp-bench report``: the grid leaderboard (Table 2 layout, Table 3 block)."""
        from .report.grid import report_grid
        from .report.runs import DEFAULT_OUT

        report_grid(runs or DEFAULT_RUNS, out or DEFAULT_OUT)
