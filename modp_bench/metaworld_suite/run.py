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

import math
import time
from pathlib import Path
from typing import Any

import torch
import yaml
from rich.console import Console

from ..errors import BenchError
from ..methods import check_config, resolve_method
from ..pipeline import base_run, check_init, done_line, metrics_tail, resolve_device, train_policy
from ..run_folder import CONFIG, METRICS, check_run_dir, write_config, write_metrics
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


def _resolve(
    method: str,
    profile: str,
    steps: int | None,
    episodes: int | None,
    overrides: dict[str, str] | None,
) -> tuple[dict[str, Any], Path]:
    user = dict(overrides or {})
    max_steps_text = user.pop("eval.max_steps", None)
    recipe = dict(MW_OVERRIDES.get(profile, {}))
    own_model = resolve_method(method, profile)[0].get("model") or {}
    recipe = {k: v for k, v in recipe.items() if not k.startswith("model.") or k[len("model.") :] in own_model}
    merged = {**recipe, **user}  # the model keys are HPT's: another policy (the MLP, a plugin) keeps its own
    if steps is not None:
        merged.pop("train.steps", None)
    cfg, path = resolve_method(method, profile, steps, episodes, merged)
    check_config(cfg, path)  # every section, before anything is written or trained
    cfg.pop("interface", None)  # the grid's observation interface; MetaWorld's one robot splits its own state
    max_steps = MAX_STEPS
    if max_steps_text is not None:
        try:
            max_steps = int(max_steps_text)
        except ValueError:
            max_steps = 0
        if not 1 <= max_steps <= MAX_STEPS:
            raise BenchError(
                f"must be an integer in [1, {MAX_STEPS}], got {max_steps_text!r}", None, "--set eval.max_steps"
            )
    cfg["eval"] = {
        "episodes": int(cfg.get("eval", {}).get("episodes", episodes)),
        "stop_at_success": True,
        "max_steps": max_steps,
    }
    if cfg.get("policy") == "expert":
        raise BenchError(
            "the scripted experts are the grid's; MetaWorld's scripted policies give its demonstrations "
            "(modp-bench collect --suite metaworld)",
            path,
            "--method",
        )
    return cfg, path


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


def run_metaworld(
    method: str,
    seed: int = 0,
    profile: str = "quick",
    steps: int | None = None,
    episodes: int | None = None,
    out: Path | None = None,
    demos: Path | None = None,
    init: Path | None = None,
    freeze_trunk: bool = False,
    overrides: dict[str, str] | None = None,
    device: str = "auto",
    tasks: str = "mt21",
    console: Console | None = None,
    progress: bool = True,
    **_grid_only: Any,
) -> dict[str, Any]:
    """Train ``method`` on the MetaWorld tasks and evaluate it on the same tasks; returns metrics.json's dict.

    Grid-only options of ``modp-bench run`` (``--group``, ``--protocol``, ``--splits``, ``--grid``) are ignored.
    """
    console = console or Console()
    names = parse_tasks(tasks)
    if seed < 0:
        raise BenchError("must be non-negative", None, "--seed")
    if freeze_trunk and init is None:
        raise BenchError("--freeze-trunk needs a pretrained trunk: give --init PATH", None, "--freeze-trunk")
    check_init(init)
    cfg, method_file = _resolve(method, profile, steps, episodes, overrides)
    dev = resolve_device(device)
    check_installed(names)
    demos = Path(demos) if demos is not None else DEFAULT_DEMOS
    out = Path(out) if out is not None else DEFAULT_RUNS
    mode = "finetune" if init is not None else "scratch"
    episodes_by_cell = _load_episodes(demos, names)
    n_demos = {t: len(episodes_by_cell[(AGENT_ID, t)]) for t in names}
    if "data.val_episodes" not in (overrides or {}):
        cfg.setdefault("data", {})["val_episodes"] = max(1, math.ceil(VAL_FRACTION * min(n_demos.values())))
    cfg.update(
        suite="metaworld",
        mode=mode,
        seed=int(seed),
        tasks=names,
        agent=AGENT_ID,
        init=str(init) if init is not None else None,
        freeze_trunk=bool(freeze_trunk),
        demos_per_task=n_demos,
        demos=str(demos),
        device=str(dev),
    )
    cfg["train"]["seed"] = int(seed)
    run_dir = run_dir_of(out, mode, method, seed)
    done = check_run_dir(run_dir, cfg, console)
    if done is not None:
        return done

    base = None
    if cfg.get("base_method"):
        base = _base_run(cfg, out, demos, steps, episodes, init, freeze_trunk, overrides, device, console, progress)

    write_config(run_dir, cfg, method_file)
    console.print(f"[bold]{method}[/] MetaWorld {mode}, {len(names)} task(s), seed {seed}: {run_dir}")
    policy, normalizers, train_info = _train(cfg, method_file, episodes_by_cell, base, run_dir, dev, console, progress)
    cells, eval_s = _evaluate(policy, normalizers, names, cfg["eval"], run_dir, dev, console, progress)
    metrics = _metrics(cfg, cells, train_info, eval_s)
    write_metrics(run_dir, metrics)
    _print_table(console, f"{method} - MetaWorld {mode} - seed {seed}", cells)
    console.print(done_line(train_info, eval_s, run_dir / METRICS))
    return metrics


def _base_run(cfg, out, demos, steps, episodes, init, freeze_trunk, overrides, device, console, progress):
    """π_base and its normalisers: the ``base_method`` run of the same mode and seed (run first when missing),
    as on the grid."""
    base_dir = run_dir_of(out, cfg["mode"], str(cfg["base_method"]), int(cfg["seed"]))

    def run_missing() -> None:
        run_metaworld(
            method=str(cfg["base_method"]),
            seed=int(cfg["seed"]),
            profile=cfg["profile"],
            steps=steps,
            episodes=episodes,
            out=out,
            demos=demos,
            init=init,
            freeze_trunk=freeze_trunk,
            overrides={k: v for k, v in (overrides or {}).items() if not k.startswith("modp.")},
            device=device,
            tasks=",".join(cfg["tasks"]),
            console=console,
            progress=progress,
        )

    base = base_run(cfg, base_dir, run_missing, console)
    base_cfg = yaml.safe_load((base_dir / CONFIG).read_text()) or {}
    if base_cfg.get("tasks") != cfg["tasks"]:
        raise BenchError(
            f"the base run was trained on other tasks ({len(base_cfg.get('tasks') or [])}); use the same --tasks",
            base_dir / CONFIG,
            "tasks",
        )
    return base


def _train(cfg, method_file, episodes_by_cell, base, run_dir, dev, console, progress):
    if not (run_dir / "checkpoint.pt").exists():
        (run_dir / VAL_ACTION_LOG).unlink(missing_ok=True)
    return train_policy(
        cfg,
        method_file,
        episodes_by_cell,
        base,
        run_dir,
        dev,
        console,
        progress,
        unit="tasks",
        make_on_log=lambda policy, dataset: ValActionLog(policy, dataset, dev, run_dir / VAL_ACTION_LOG),
    )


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


def _evaluate(policy, normalizers, tasks, ev, run_dir, dev, console, progress):
    """Evaluate every task, saving each finished task to eval_tasks.json (a rerun skips it)."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from ..evaluate import load_partial, save_partial

    episodes, max_steps = int(ev["episodes"]), int(ev["max_steps"])
    partial = run_dir / EVAL_PARTIAL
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
                _actor(policy, normalizers, t, dev),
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


def _metrics(cfg, cells, train_info, eval_s) -> dict[str, Any]:
    n = len(cells)
    once = sum(c["success_once"] for c in cells.values()) / n if n else 0.0
    end = sum(c["success_at_end"] for c in cells.values()) / n if n else 0.0
    env_steps = sum(c.get("mean_steps", 0.0) * c["episodes"] for c in cells.values())
    return {
        "suite": "metaworld",
        "method": cfg["method"],
        "mode": cfg["mode"],
        "seed": cfg["seed"],
        "profile": cfg["profile"],
        "train_steps": int(cfg["train"]["steps"]),
        "tasks": cfg["tasks"],
        "demos_per_task": min(cfg["demos_per_task"].values()),
        "val_episodes_per_task": int(cfg["data"]["val_episodes"]),
        "init": cfg["init"],
        "freeze_trunk": cfg["freeze_trunk"],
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
