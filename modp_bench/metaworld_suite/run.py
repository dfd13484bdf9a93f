"""``modp-bench run --suite metaworld``: one multi-task policy over the selected MetaWorld tasks (paper Table 1).

The MetaWorld suite's adapter over :mod:`modp_bench.pipeline`: its tasks, env and evaluation. The policy is the
method's own (``baselines/<method>.yaml``: any registered policy, or MoDP on an HPT π_base) with state
observations, agent key ``"sawyer"`` (the one robot) and env key = the task name, so there is one agent
stem and one head, and one env stem per task. MoDP's agent prototypes therefore see a single embodiment while
its env prototypes are shared over the tasks (docs/metaworld.md, "What plays agent and environment").

Training is :func:`modp_bench.pipeline.train_policy` over the cells ``("sawyer", task)``, with about 10% of
each task's demonstrations held out for the validation loss logged in ``train_log.csv`` (Fig. 3). Evaluation is
:func:`modp_bench.metaworld_suite.env.evaluate_task` driving :class:`modp_bench.evaluate.PolicyActor`: 30
seeded episodes per task, success at any step.

Modes: ``scratch`` (default) trains everything from random initialisation; ``finetune`` (``--init PATH``, with
``--freeze-trunk`` for the paper's setting) starts the trunk from a pretrained HPT trunk read from a local file.
The run folder is ``<out>/<mode>/<method>/seed<k>/`` with config.yaml, train_log.csv, checkpoint.pt,
eval_tasks.json (tasks evaluated so far) and, last, metrics.json (``"suite": "metaworld"``, ``cells`` keyed by
task). A complete run is skipped; a partial one resumes; a folder holding another config is an error.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from rich.console import Console

from ..config import RunConfig, bounded, load_section
from ..errors import BenchError
from ..grid.config import load_yaml
from ..methods import check_config, check_steps_of_in_suite, resolve_method, suite_overrides
from ..pipeline import RunPlan, RunRequest, check_init, metrics_tail, resolve_device
from ..policies import get_policy_spec
from ..run_folder import CONFIG
from .collect import DEFAULT_OUT as DEFAULT_DEMOS
from .collect import load_task_episodes
from .env import AGENT_ID, MAX_STEPS, evaluate_task
from .tasks import check_installed, parse_tasks

DEFAULT_RUNS = Path("results/metaworld/runs")  # under the current folder (docs/architecture.md)
EVAL_PARTIAL = "eval_tasks.json"
VAL_ACTION_LOG = "val_action_loss.csv"
VAL_FRACTION = 0.10
#: MetaWorld's recipe, applied over the method file before the user's ``--set`` (which wins): Table 1 is its own
#: setting and keeps the recipe its committed runs were made with when the grid's changes (docs/metaworld.md,
#: "Recipe"): 8 samples per task per step (168 over 21 tasks), lr 1e-3, an HPT of width 128 with 8 heads (model
#: keys only where the method's model has them).
MW_OVERRIDES: dict[str, dict[str, str]] = {
    "quick": {
        "train.batch_size": "168",
        "train.batch_per_cell": "0",
        "train.lr": "1e-3",
        "train.steps": "2000",
        "train.val_every": "100",
        "model.d_model": "128",
        "model.n_heads": "8",
    },
    "paper": {"train.batch_size": "1024", "train.batch_per_cell": "0"},
}


def run_dir_of(out: Path, mode: str, method: str, seed: int) -> Path:
    return Path(out) / mode / method / f"seed{seed}"


@dataclass
class MetaWorldEvalConfig:
    """MetaWorld's ``eval:`` (Table 1's protocol): episodes per task, success at any step, MetaWorld's limit."""

    episodes: int = bounded(30, ge=1)
    stop_at_success: bool = True
    max_steps: int = bounded(MAX_STEPS, ge=1, le=MAX_STEPS)


def _load_episodes(demos: Path, tasks: list[str]) -> dict[tuple[str, str], list]:
    from .collect import task_paths

    missing = [t for t in tasks if not task_paths(demos, t)[1].exists()]
    if missing:
        names = ",".join(missing)
        out = "" if Path(demos).resolve() == DEFAULT_DEMOS.resolve() else f" --out {demos}"
        raise BenchError(
            f"no demonstrations for {len(missing)} task(s) ({names}); collect them first: "
            f"modp-bench collect --suite metaworld --tasks {names}{out}",
            demos,
            "--demos",
        )
    return {(AGENT_ID, t): load_task_episodes(demos, t) for t in tasks}


class MetaWorldSuite:
    """MetaWorld's tasks as a :class:`~modp_bench.pipeline.Suite`: one multi-task policy trained and evaluated
    on the same tasks (``--tasks``); ``--init`` selects the finetune mode."""

    name = "metaworld"
    unit = "tasks"
    default_runs = DEFAULT_RUNS

    def resolve(self, request: RunRequest) -> tuple[RunConfig, Path]:
        """The method under MetaWorld's recipe (:data:`MW_OVERRIDES`, then the method file's ``suites.metaworld``,
        then the user's ``--set``, which win); the
        grid's observation interface dropped (MetaWorld's one robot splits its own state) and the evaluation
        section MetaWorld's own (``--set eval.max_steps=N`` is its limit)."""
        user = dict(request.overrides)
        max_steps_text = user.pop("eval.max_steps", None)
        recipe = dict(MW_OVERRIDES.get(request.profile, {}))
        own, own_path = resolve_method(request.method, request.profile)
        if not get_policy_spec(str(own.get("policy")), own_path).trains:
            raise BenchError(
                f"MetaWorld runs trained policies only, and {own.get('policy')!r} trains none", own_path, "policy"
            )
        check_steps_of_in_suite(request.method, "metaworld")
        own_model = own.get("model") or {}
        recipe = {k: v for k, v in recipe.items() if not k.startswith("model.") or k[len("model.") :] in own_model}
        # the model keys are HPT's: another policy (the MLP, a plugin) keeps its own; the method file's own
        # ``suites.metaworld`` section goes over the recipe, the user's --set over both
        merged = {**recipe, **suite_overrides(request.method, "metaworld"), **user}
        if request.steps is not None:
            merged.pop("train.steps", None)
        raw, path = resolve_method(request.method, request.profile, request.steps, request.episodes, merged)
        cfg = check_config(raw, path)
        max_steps: Any = MAX_STEPS
        if max_steps_text is not None:
            try:
                max_steps = int(max_steps_text)
            except ValueError:
                max_steps = max_steps_text
        ev = load_section(
            MetaWorldEvalConfig,
            {"episodes": cfg.eval.episodes, "stop_at_success": True, "max_steps": max_steps},
            None,
            "--set eval",
        )
        return cfg.replace(interface=None, eval=ev), path

    def run_dir(self, request: RunRequest) -> Path:
        out = Path(request.out) if request.out is not None else DEFAULT_RUNS
        return run_dir_of(out, "finetune" if request.init is not None else "scratch", request.method, request.seed)

    def plan(self, request: RunRequest, cfg: RunConfig, method_file: Path) -> RunPlan:
        names = parse_tasks(request.tasks)
        if request.freeze_trunk and request.init is None:
            raise BenchError("--freeze-trunk needs a pretrained trunk: give --init PATH", None, "--freeze-trunk")
        init_digest = check_init(request.init)
        dev = resolve_device(request.device)
        check_installed(names)
        demos = Path(request.demos) if request.demos is not None else DEFAULT_DEMOS
        mode = "finetune" if request.init is not None else "scratch"
        episodes = _load_episodes(demos, names)
        n_demos = {t: len(episodes[(AGENT_ID, t)]) for t in names}
        if "data.val_episodes" not in request.overrides:
            val = max(1, math.ceil(VAL_FRACTION * min(n_demos.values())))
            cfg = cfg.replace(data=dataclasses.replace(cfg.data, val_episodes=val))
        cfg = cfg.with_run(
            suite="metaworld",
            mode=mode,
            seed=int(request.seed),
            tasks=names,
            agent=AGENT_ID,
            init=str(request.init) if request.init is not None else None,
            freeze_trunk=bool(request.freeze_trunk),
            **({"init_digest": init_digest} if init_digest else {}),
            demos_per_task=n_demos,
            demos=str(demos),
            device=str(dev),
        )
        cells = [(AGENT_ID, t) for t in names]
        return RunPlan(
            cfg=cfg,
            method_file=method_file,
            run_dir=self.run_dir(request),
            train_cells=cells,
            eval_cells=cells,
            device=dev,
            title=f"MetaWorld {mode} - seed {request.seed}",
            extra={"episodes": episodes},
        )

    def load_episodes(self, plan: RunPlan) -> dict[tuple[str, str], list]:
        return plan.extra["episodes"]

    def check_base(self, plan: RunPlan, base_dir: Path) -> None:
        base_cfg = load_yaml(base_dir / CONFIG) or {}
        if base_cfg.get("tasks") != plan.cfg.record["tasks"]:
            raise BenchError(
                f"the base run was trained on other tasks ({len(base_cfg.get('tasks') or [])}); use the same --tasks",
                base_dir / CONFIG,
                "tasks",
            )

    def before_training(self, plan: RunPlan, episodes: dict, console: Console) -> dict[str, Any]:
        if not (plan.run_dir / "checkpoint.pt").exists():
            (plan.run_dir / VAL_ACTION_LOG).unlink(missing_ok=True)
        return {}

    def on_log(self, plan: RunPlan):
        return lambda policy, dataset: ValActionLog(policy, dataset, plan.device, plan.run_dir / VAL_ACTION_LOG)

    def actors(self, plan: RunPlan, policy: torch.nn.Module, normalizers, record: list | None):
        return lambda agent, task: _actor(policy, normalizers, task, plan.device)

    def load_eval_episodes(self, plan: RunPlan) -> dict[tuple[str, str], list]:
        return {}  # the evaluation tasks are the training tasks: their validation batches are the training ones

    def evaluate(self, plan: RunPlan, make_actor, console: Console, progress: bool, partial: str | None = None):
        names = [t for _, t in plan.eval_cells]
        return _evaluate(make_actor, names, plan.cfg.eval, plan.run_dir, console, progress, partial or EVAL_PARTIAL)

    def metrics(self, plan: RunPlan, cells: dict, train_info: dict[str, Any], eval_s: float) -> dict[str, Any]:
        return _metrics(plan.cfg, cells, train_info, eval_s)

    def print_results(self, console: Console, title: str, cells: dict) -> None:
        _print_table(console, title, cells)

    def collect(self, *, tasks: str, episodes: int | None, workers: int, out: Path | None, **_: Any) -> None:
        """``modp-bench collect --suite metaworld``: MetaWorld's scripted policies' demonstrations."""
        from .collect import collect_cmd

        collect_cmd(tasks=tasks, episodes=episodes, workers=workers, out=out)

    def report(self, runs: Path | None, out: Path | None) -> None:
        """``modp-bench report --suite metaworld``: Table 1 from the MetaWorld runs."""
        from .report import report_metaworld

        report_metaworld(runs or DEFAULT_RUNS, out or Path("results/metaworld"))


class ValActionLog:
    """``on_log`` hook of :func:`modp_bench.train.train`: at every validation step, the imitation loss alone
    (``logs["action_loss"]``) on the held-out episodes, appended to ``val_action_loss.csv``.

    train_log.csv's ``val_loss`` is each method's whole objective (MoDP adds λ·L_AEPD), so HPT's and MoDP's
    ``val_loss`` are not on one scale; this column is (Fig. 3 compares them). A resumed run appends the steps it
    recomputes again; readers keep the last row per step.
    """

    def __init__(self, policy: torch.nn.Module, dataset, device: torch.device, path: Path) -> None:
        from ..data.dataset import to_device

        self.policy, self.path = policy, path
        self.val = to_device(dataset.val_batches(), device)

    def __call__(self, row: dict[str, Any]) -> None:
        if row.get("val_loss", "") == "" or not self.val:
            return
        was_training = self.policy.training
        self.policy.eval()
        try:
            with torch.no_grad():
                loss, logs = self.policy.compute_loss(self.val)
        finally:
            self.policy.train(was_training)
        value = float(logs.get("action_loss", float(loss)))
        new = not self.path.exists()
        with self.path.open("a") as f:
            if new:
                f.write("step,val_action_loss\n")
            f.write(f"{int(row['step'])},{value}\n")


def _evaluate(make_actor, tasks, ev, run_dir, console, progress, partial: str = EVAL_PARTIAL):
    """Evaluate every task, saving each finished task to eval_tasks.json (a rerun skips it)."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from ..evaluate import load_partial, save_partial

    episodes, max_steps = int(ev.episodes), int(ev.max_steps)
    partial = run_dir / partial
    settings = {"episodes": episodes, "max_steps": max_steps}
    done = load_partial(partial, settings, defaults={"max_steps": MAX_STEPS})
    cells: dict[str, dict[str, Any]] = {}
    bar = Progress(
        TextColumn("[bold]eval {task.fields[name]}"),
        BarColumn(),
        TextColumn("step {task.completed:.0f}/{task.total:.0f}"),
        TimeElapsedColumn(),
        console=console,
        disable=not progress,
    )
    with bar:
        for t in tasks:
            if t in done:
                cells[t] = done[t]
                continue
            t0 = time.perf_counter()
            job = bar.add_task("eval", total=max_steps, name=t)
            summary = evaluate_task(
                t,
                make_actor(AGENT_ID, t),
                episodes,
                max_steps=max_steps,
                on_step=lambda s, job=job: bar.update(job, completed=s + 1),
            )
            summary["wall_s"] = round(time.perf_counter() - t0, 3)
            bar.update(job, description=f"{summary['successes_once']}/{episodes}")
            bar.remove_task(job)
            console.print(f"{t}: {summary['successes_once']}/{episodes} ({summary['wall_s']:.0f} s)")
            cells[t] = done[t] = summary
            save_partial(partial, settings, done)
    eval_s = float(sum(c.get("wall_s", 0.0) for c in cells.values()))
    return cells, eval_s


def _actor(policy: torch.nn.Module, normalizers, task: str, device: torch.device):
    """The policy on one task, as :func:`evaluate_task` calls it: raw observation batches in, actions out."""
    from ..evaluate import PolicyActor

    try:
        return PolicyActor(policy, normalizers, AGENT_ID, task, device).act_arrays
    except KeyError as exc:
        raise BenchError(str(exc.args[0]), None, f"task {task}") from None


def _metrics(cfg: RunConfig, cells, train_info, eval_s) -> dict[str, Any]:
    n = len(cells)
    once = sum(c["success_once"] for c in cells.values()) / n if n else 0.0
    end = sum(c["success_at_end"] for c in cells.values()) / n if n else 0.0
    env_steps = sum(c.get("mean_steps", 0.0) * c["episodes"] for c in cells.values())
    return {
        "suite": "metaworld",
        "method": cfg.method,
        "mode": cfg.record["mode"],
        "seed": cfg.seed,
        "profile": cfg.profile,
        "train_steps": int(cfg.train.steps),
        "tasks": cfg.record["tasks"],
        "demos_per_task": min(cfg.record["demos_per_task"].values()),
        "val_episodes_per_task": int(cfg.data.val_episodes),
        "init": cfg.init,
        "freeze_trunk": cfg.freeze_trunk,
        **metrics_tail(
            cells,
            (once, end),
            train_info,
            eval_s,
            env_steps,
            eval_s_per_task={k: v.get("wall_s") for k, v in cells.items()},
        ),
    }


def _print_table(console: Console, title: str, cells: dict[str, dict[str, Any]]) -> None:
    from rich.table import Table

    table = Table(title=title)
    for col in ("task", "success (any step)", "mean steps"):
        table.add_column(col, justify="left" if col == "task" else "right")
    for t, c in cells.items():
        table.add_row(t, f"{c['success_once']:.2f} ({c['successes_once']}/{c['episodes']})", f"{c['mean_steps']:.0f}")
    if cells:
        table.add_section()
        avg = sum(c["success_once"] for c in cells.values()) / len(cells)
        table.add_row("average", f"{avg:.2f}", "")
    console.print(table)
