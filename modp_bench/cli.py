"""The ``modp-bench`` command line: a thin typer app. Each command parses options and calls one function.

Heavy imports (torch, mani_skill) happen inside the commands so ``modp-bench --help`` stays fast.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from functools import wraps
from pathlib import Path
from typing import Any

import typer
from typer.core import TyperCommand, TyperGroup

from .errors import BenchError
from .runtime import configure
from .seeds import DEFAULT_RUN_SEEDS

configure()

FLAG = ""  # metavar of on/off flags: typer would show "<bool>", as if the flag took a value


class _FlagHelp:
    """``--help`` shown as the flag it is (typer gives click's help option the ``<bool>`` metavar)."""

    def get_help_option(self, ctx: Any) -> Any:
        option = super().get_help_option(ctx)  # type: ignore[misc]
        if option is not None:
            option.metavar = FLAG
        return option


class _Command(_FlagHelp, TyperCommand):
    pass


class _Group(_FlagHelp, TyperGroup):
    pass


app = typer.Typer(
    cls=_Group,
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,  # help texts are plain: "[default: 50]" is text, not markup
    help="Benchmark compositional generalization of cross-embodiment policies (MoDP vs HPT).",
)


@app.callback()
def main_options() -> None:
    """Benchmark compositional generalization of cross-embodiment policies (MoDP vs HPT)."""
    from .runtime import threads

    try:
        threads()
    except ValueError as exc:
        typer.secho(f"error: {exc}", fg=typer.colors.RED, err=True)
        raise typer.Exit(code=2) from None


def _user_errors(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Turn a BenchError into one line on stderr and exit status 2."""

    @wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except BenchError as exc:
            typer.secho(f"error: {exc}", fg=typer.colors.RED, err=True)
            raise typer.Exit(code=2) from None

    return wrapper


def command(*args: Any, **kwargs: Any) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    def deco(fn: Callable[..., Any]) -> Callable[..., Any]:
        return app.command(*args, cls=_Command, **kwargs)(_user_errors(fn))

    return deco


GRID_OPT = typer.Option(None, "--grid", help="Grid YAML (default: the packaged 5x5 grid).")


@command()
def doctor(grid: Path | None = GRID_OPT) -> None:
    """Check the installation: python, torch, Vulkan, ManiSkill, assets per agent, MetaWorld."""
    from .doctor import run_doctor

    raise typer.Exit(code=run_doctor(grid))


@command("grid")
def grid_cmd(
    grid: Path | None = GRID_OPT,
    check: bool = typer.Option(
        False, "--check", help="Build, reset and step every cell; report pass/fail.", metavar=FLAG
    ),
    json_out: bool = typer.Option(False, "--json", help="Print JSON instead of tables.", metavar=FLAG),
    cells: str = typer.Option("all", "--cells", help="Cells to check: all, or a1:e4,a2:* ..."),
    steps: int = typer.Option(5, "--steps", help="Steps per cell for --check."),
) -> None:
    """Show the 5x5 grid (agents, envs, per-cell dims and control mode); --check builds every cell."""
    from .grid.show import show_grid

    raise typer.Exit(code=show_grid(grid, check=check, as_json=json_out, cells=cells, steps=steps))


@command("make-splits")
def make_splits(
    protocol: str = typer.Option(
        "canonical", "--protocol", help="canonical | paper (Table 2's lists) | block (whole cross blocks held out)"
    ),
    seed: int = typer.Option(0, "--seed", help="Seed of the draw (canonical; block's in-domain)."),
    out: Path = typer.Option(Path("splits"), "--out", help="Folder for <protocol>/<group>.yaml."),
    force: bool = typer.Option(False, "--force", help="Overwrite split files that differ.", metavar=FLAG),
    grid: Path | None = GRID_OPT,
) -> None:
    """Write one split YAML per evaluation group (Table 2 / Definition 1)."""
    from .splits import make_splits_cmd

    make_splits_cmd(protocol=protocol, seed=seed, out=out, force=force, grid_path=grid)


@command("check-splits")
def check_splits(
    files: list[Path] = typer.Argument(..., help="Split YAML files."),
    grid: Path | None = GRID_OPT,
) -> None:
    """Validate split files against Definition 1; report the paper's inconsistencies as warnings."""
    from .splits import check_splits_cmd

    raise typer.Exit(code=check_splits_cmd(files, grid_path=grid))


@command()
def experts(
    cells: str = typer.Option("all", "--cells", help="Cells: all, or a1:e4,a2:* ..."),
    episodes: int = typer.Option(50, "--episodes", help="Episodes per cell."),
    out: Path = typer.Option(Path("results"), "--out", help="Folder for experts.md and experts.csv."),
    workers: int = typer.Option(1, "--workers", help="Cells run in parallel processes."),
    grid: Path | None = GRID_OPT,
) -> None:
    """Run the scripted expert in each cell; write results/experts.md and experts.csv."""
    from .experts.report import experts_cmd

    experts_cmd(cells=cells, episodes=episodes, out=out, workers=workers, grid_path=grid)


@command()
def collect(
    suite: str = typer.Option("grid", "--suite", help="grid | metaworld"),
    cells: str = typer.Option("all", "--cells", help="grid suite: cells"),
    tasks: str = typer.Option(
        "mt21", "--tasks", help="metaworld suite: mt21, pretrain (the 29 other MT50 tasks) or name,name"
    ),
    episodes: int = typer.Option(None, "--episodes", help="Successful demos per cell/task [default: 50]."),
    workers: int = typer.Option(1, "--workers", help="Cells / tasks collected in parallel processes."),
    out: Path = typer.Option(None, "--out", help="Default data/demos (grid) or data/metaworld."),
    grid: Path | None = GRID_OPT,
) -> None:
    """Collect N successful scripted demonstrations per cell (ManiSkill trajectory format), resumably."""
    from .suites import get_suite

    get_suite(suite).collect(cells=cells, tasks=tasks, episodes=episodes, workers=workers, out=out, grid_path=grid)


def _parse_sets(values: list[str]) -> dict[str, str]:
    out = {}
    for v in values:
        if "=" not in v:
            raise BenchError(f"{v!r} is not KEY=VALUE", None, "--set")
        k, val = v.split("=", 1)
        out[k.strip()] = val.strip()
    return out


@command()
def run(
    method: str = typer.Option(
        ..., "--method", help="A method file of baselines/: hpt, mlp, modp, oracle, expert, ..."
    ),
    group: str = typer.Option("cross-domain", "--group", help="in-domain | cross-agent | cross-env | cross-domain"),
    suite: str = typer.Option("grid", "--suite", help="grid | metaworld"),
    protocol: str = typer.Option("canonical", "--protocol", help="canonical | paper | block (which splits/ folder)."),
    seed: int = typer.Option(0, "--seed", help="Training seed (every RNG of the run)."),
    profile: str = typer.Option("quick", "--profile", help="quick (2-core CPU) | paper (GPU)"),
    steps: int = typer.Option(None, "--steps", help="Override training steps."),
    episodes: int = typer.Option(
        None, "--episodes", help="Evaluation episodes per held-out cell/task [default: the method's eval.episodes]."
    ),
    out: Path = typer.Option(None, "--out", help="Default results/runs (grid) or results/metaworld/runs."),
    demos: Path = typer.Option(None, "--demos", help="Demonstrations folder [default: data/demos]."),
    splits_dir: Path = typer.Option(Path("splits"), "--splits", help="Folder of <protocol>/<group>.yaml."),
    init: Path = typer.Option(None, "--init", help="Load a pretrained HPT trunk from a local checkpoint."),
    freeze_trunk: bool = typer.Option(
        False, "--freeze-trunk", help="Keep the (pretrained) trunk's weights fixed.", metavar=FLAG
    ),
    sets: list[str] = typer.Option(
        [], "--set", help="Config override, e.g. modp.num_prototypes=4 or interface=per-agent"
    ),
    device: str = typer.Option("auto", "--device", help="auto | cpu | cuda"),
    tasks: str = typer.Option(
        "mt21", "--tasks", help="metaworld suite: mt21, pretrain (the 29 other MT50 tasks) or name,name"
    ),
    grid: Path | None = GRID_OPT,
) -> None:
    """Train a method on a split's training cells and evaluate it on the held-out cells."""
    from .pipeline import RunRequest
    from .pipeline import run as run_pipeline

    request = RunRequest(
        method=method,
        seed=seed,
        profile=profile,
        steps=steps,
        episodes=episodes,
        out=out,
        demos=demos,
        init=init,
        freeze_trunk=freeze_trunk,
        overrides=_parse_sets(sets),
        device=device,
        group=group,
        protocol=protocol,
        splits_dir=splits_dir,
        grid_path=grid,
        tasks=tasks,
    )
    from .suites import get_suite

    run_pipeline(get_suite(suite), request)


@command()
def sweep(
    protocol: str = typer.Option("canonical", "--protocol", help="canonical | paper | block"),
    groups: str = typer.Option("all", "--groups", help="all, or in-domain,cross-agent,cross-env,cross-domain"),
    methods: str = typer.Option("hpt,modp", "--methods", help="Comma list of method files of baselines/."),
    seeds: str = typer.Option(
        ",".join(map(str, DEFAULT_RUN_SEEDS)), "--seeds", help="Comma list or LOW-HIGH, e.g. 0-2."
    ),
    workers: int = typer.Option(1, "--workers", help="Runs at a time (each gets cpu_count // workers threads)."),
    backend: str = typer.Option("local", "--backend", help="local | ray"),
    address: str = typer.Option(None, "--address", help="Ray cluster address (backend ray)."),
    profile: str = typer.Option("quick", "--profile", help="quick (2-core CPU) | paper (GPU)"),
    episodes: int = typer.Option(
        None, "--episodes", help="Evaluation episodes per held-out cell [default: each method's eval.episodes]."
    ),
    out: Path = typer.Option(Path("results/runs"), "--out", help="Runs folder."),
    sets: list[str] = typer.Option([], "--set", help="Config override passed to every run, e.g. interface=shared."),
    demos: Path = typer.Option(None, "--demos", help="Demonstrations folder of every run [default: data/demos]."),
    splits_dir: Path = typer.Option(Path("splits"), "--splits", help="Folder of <protocol>/<group>.yaml."),
    grid: Path | None = GRID_OPT,
) -> None:
    """Run every (group, method, seed) not already complete, each in its own process."""
    from .sweep import sweep_cmd

    code = sweep_cmd(
        protocol=protocol,
        groups=groups,
        methods=methods,
        seeds=seeds,
        workers=workers,
        backend=backend,
        address=address,
        profile=profile,
        episodes=episodes,
        out=out,
        overrides=_parse_sets(sets),
        splits_dir=splits_dir,
        grid_path=grid,
        demos=demos,
    )
    raise typer.Exit(code=code)


@command()
def report(
    suite: str = typer.Option("grid", "--suite", help="grid | metaworld"),
    runs: Path = typer.Option(None, "--runs", help="Default results/runs (grid) or results/metaworld/runs."),
    out: Path = typer.Option(None, "--out", help="Default results/ (grid) or results/metaworld/."),
) -> None:
    """Write leaderboard.md/.csv/.json and PNG charts from finished runs (Table 2/3, or Table 1)."""
    from .suites import get_suite

    get_suite(suite).report(runs, out)


@command()
def bench(
    what: str = typer.Argument(
        "train",
        help="train (hpt, modp, mlp: samples/s, CPU per sample) | modp (MoDP step-cost bars) | routing (top-k "
        "vs exact, --run)",
    ),
    steps: int = typer.Option(20, "--steps", help="train / modp: timed optimiser steps."),
    out: Path = typer.Option(Path("results"), "--out", help="Folder for the bench_*.md file."),
    run: Path | None = typer.Option(None, "--run", help="routing: a finished MoDP run folder (read only)."),
    episodes: int = typer.Option(30, "--episodes", help="routing: evaluation episodes per held-out cell and mode."),
    methods: str | None = typer.Option(
        None,
        "--methods",
        help="train: NAME[@INTERFACE],... method files to time, plugins included "
        "[default: hpt,modp,mlp,hpt@per-agent,mlp@per-agent].",
    ),
    grid: Path | None = GRID_OPT,
) -> None:
    """Micro-benchmarks (not tests): training speed per method, MoDP routing costs, top-k vs exact."""
    from .bench import bench_cmd

    bench_cmd(what=what, steps=steps, out=out, run=run, episodes=episodes, grid_path=grid, methods=methods)


def main() -> None:  # pragma: no cover - console entry for `python -m modp_bench`
    app(sys.argv[1:])


@command(context_settings={"allow_extra_args": True, "ignore_unknown_options": True, "help_option_names": []})
def replay(ctx: typer.Context) -> None:
    """ManiSkill's replay_trajectory with the grid's robots and envs registered; every option is passed to it
    (e.g. --traj-path data/demos/a5_e4.h5 --use-env-states; --help lists them)."""
    import multiprocessing as mp

    from .replay import main

    if mp.get_start_method(allow_none=True) is None:
        mp.set_start_method("spawn")  # as ManiSkill's own entry point
    main(list(ctx.args))
