"""The run pipeline (docs/architecture.md, "Run folders"): :func:`run` takes a :class:`Suite` and a
:class:`RunRequest` through one sequence -- resolve the typed config, check every input, run the base run,
write config.yaml, train, evaluate, write metrics.json -- and holds what that needs: building a registered policy
(:mod:`modp_bench.policies`; ``--init``'s pretrained trunk), training it on a dataset of cells, loading a finished
run back, and the keys that close every metrics.json. The run folder itself is :mod:`modp_bench.run_folder`.

The suites are adapters: the grid (:mod:`modp_bench.run`: splits, ManiSkill cells, the lockstep harness) and
MetaWorld (:mod:`modp_bench.metaworld_suite.run`: tasks, its env).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import torch
from rich.console import Console

from . import provenance
from .config import MAX_SEED, RunConfig, as_dict
from .data.normalize import Normalizers
from .errors import BenchError, check_out_dir
from .policies import hook
from .run_folder import (
    METRICS,
    check_run_dir,
    complete_metrics,
    demos_differ,
    lock_run_dir,
    write_config,
    write_metrics,
)


def resolve_device(device: str) -> torch.device:
    d = str(device).strip().lower()
    if d == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if d == "cpu":
        return torch.device("cpu")
    if d.startswith("cuda"):
        if not torch.cuda.is_available():
            raise BenchError("CUDA is not available in this torch build / on this machine", None, "--device")
        return torch.device(d)
    raise BenchError(f"unknown device {device!r} (known: auto, cpu, cuda)", None, "--device")


_HPT_RENAMES = (("norm_1.", "ln1."), ("norm_2.", "ln2."), ("mlp.fc1.", "fc1."), ("mlp.fc2.", "fc2."))


def trunk_state_from(ckpt: dict[str, Any]) -> tuple[dict[str, torch.Tensor], list[str]]:
    """The trunk weights of a checkpoint in our key names, and the keys that had no counterpart.

    Accepts our own training checkpoints, a bare state dict of our :class:`~modp_bench.models.trunk.Trunk`, and
    the official HPT format (liruiw/HPT ``trunk.pth``: ``trunk.blocks.<i>.{norm_1, attn, norm_2, mlp.fc1,
    mlp.fc2}``; also a full policy state dict with a ``trunk.trunk.`` prefix). HPT's ``attn.bias_k/bias_v``
    and ``pre_transformer_layer`` have no counterpart here and are skipped (reported).
    """
    from .checkpoint import CHECKPOINT_FORMAT

    if ckpt.get("format") == CHECKPOINT_FORMAT:
        sd = ckpt["model"]
    else:
        sd = ckpt.get("state_dict", ckpt.get("model", ckpt))
    if not isinstance(sd, dict):
        return {}, []
    out: dict[str, torch.Tensor] = {}
    skipped: list[str] = []
    for key, value in sd.items():
        if not isinstance(value, torch.Tensor):
            continue
        k = str(key)
        while k.startswith("trunk."):
            k = k[len("trunk.") :]
        if not (k.startswith("blocks.") or k.startswith("ln_f.")):
            if str(key).startswith("trunk."):
                skipped.append(str(key))
            continue
        for old, new in _HPT_RENAMES:
            k = k.replace(old, new)
        if k.endswith(("attn.bias_k", "attn.bias_v")):
            skipped.append(str(key))
            continue
        out[k] = value
    return out, skipped


def load_pretrained_trunk(policy: torch.nn.Module, path: Path, console: Console) -> None:
    """``--init PATH``: copy a pretrained trunk into ``policy.trunk`` (``torch.load(weights_only=True)``)."""
    from .checkpoint import load_checkpoint

    state, skipped = trunk_state_from(load_checkpoint(path))
    own = policy.trunk.state_dict()
    if not state:
        raise BenchError("no trunk weights found (expected HPT 'trunk.blocks.*' or a modp-bench checkpoint)", path)
    for k, v in own.items():
        if k.startswith("ln_f.") and k not in state:
            continue  # HPT has no final norm: keep ours
        if k not in state:
            raise BenchError(f"pretrained trunk lacks {k!r} (fewer blocks than model.n_blocks?)", path, "--init")
        if tuple(state[k].shape) != tuple(v.shape):
            raise BenchError(
                f"{k}: shape {tuple(state[k].shape)} != model's {tuple(v.shape)} (choose the matching size, e.g. "
                "--set model_size=small for HPT-Small)",
                path,
                "--init",
            )
    extra = sorted(set(state) - set(own))
    if extra:
        raise BenchError(f"pretrained trunk has more blocks than the model (e.g. {extra[0]!r})", path, "--init")
    policy.trunk.load_state_dict({k: state.get(k, v) for k, v in own.items()})
    note = f", skipped {len(skipped)} tensors without a counterpart ({skipped[0]}, ...)" if skipped else ""
    console.print(f"--init: loaded {len(own)} trunk tensors from {path}{note}")


def check_init(init: Path | None) -> str | None:
    """``--init PATH`` exists and holds trunk weights (read before anything is written); the trunk's digest
    (SHA-256 of its tensors' names and values, first 16 hex), which the run records as ``init_digest`` so that
    a run is never resumed, nor its seeds pooled unnoticed, on another trunk saved at the same path."""
    if init is None:
        return None
    if not Path(init).is_file():
        raise BenchError("file not found", init, "--init")
    import hashlib

    from .checkpoint import load_checkpoint

    state = trunk_state_from(load_checkpoint(init))[0]
    if not state:
        raise BenchError("no trunk weights found (expected HPT 'trunk.blocks.*' or a modp-bench checkpoint)", init)
    digest = hashlib.sha256()
    for name in sorted(state):
        digest.update(name.encode())
        digest.update(state[name].detach().cpu().contiguous().numpy().tobytes())
    return digest.hexdigest()[:16]


def build_policy(
    cfg: RunConfig,
    dims: tuple[dict, dict, dict],
    base: torch.nn.Module | None,
    method_file: Path,
    console: Console,
    sharing: dict | None = None,
) -> torch.nn.Module:
    """The policy to train, built right after seeding every RNG with ``cfg.seed``: a registered policy built from
    its model section (with ``--init``'s pretrained trunk; continuing ``base`` where the method has a base run),
    or one the registry turns ``base`` into (MoDP on π_base). ``--freeze-trunk`` fixes the trunk's weights
    (inside MoDP those of π_base's trunk: the paper's "finetune" column; the masks still follow Eq. 12)."""
    from .policies import build_policy_model, trunk_of
    from .train import seed_everything

    seed_everything(int(cfg.seed))
    spec = cfg.spec
    if spec.from_base is None:
        policy = build_policy_model(cfg.policy, cfg.model, dims, sharing, method_file)
        if base is not None:
            continue_base(policy, base, method_file)
        if cfg.init is not None:
            if trunk_of(policy) is None:
                raise BenchError(f"--init loads a trunk; policy {cfg.policy!r} has none", None, "--init")
            load_pretrained_trunk(policy, Path(cfg.init), console)
    else:
        if base is None:
            raise BenchError(
                f"policy {cfg.policy} builds on a finished {spec.base_policy} run: name it with base_method:",
                method_file,
                "base_method",
            )
        policy = spec.from_base(base, cfg, method_file)
    if cfg.freeze_trunk:
        trunk = trunk_of(policy)
        if trunk is None:
            raise BenchError(f"policy {cfg.policy!r} has no trunk to freeze", None, "--freeze-trunk")
        for p in trunk.parameters():
            p.requires_grad_(False)
    return policy


def continue_base(policy: torch.nn.Module, base: torch.nn.Module, method_file: Path) -> None:
    """A method with ``base_method:`` whose policy is not MoDP starts from its base run's weights (the same policy
    and model; ``methods.check_config`` checks that before the base run trains): ``hpt-equal-steps`` is π_base
    trained on with the HPT loss for MoDP's fine-tuning steps."""
    try:
        policy.load_state_dict(base.state_dict())
    except RuntimeError as exc:
        raise BenchError(
            f"the base run's weights do not fit this model ({str(exc).splitlines()[0]})", method_file, "base_method"
        ) from None


def checkpoint_extra(
    cfg: RunConfig, dims: tuple[dict, dict, dict], sharing: dict | None = None, demos: dict | None = None
) -> dict[str, Any]:
    """What a checkpoint keeps besides the weights so that :func:`load_policy_run` can rebuild the policy, and
    the fingerprints of the demonstrations it is trained on (``demos``, checked on resume)."""
    extra = {"model": as_dict(cfg.model), "dims": [dict(d) for d in dims], "policy": cfg.policy}
    if sharing is not None:
        extra["sharing"] = sharing
    if demos is not None:
        extra["demos"] = dict(demos)
    return extra


def check_resumed_demos(run_dir: Path, demos: dict[str, str]) -> None:
    """Refuse to resume a checkpoint trained on other demonstrations than ``demos``: its policy would be a
    mixture of two collections that no metrics.json could name."""
    from .checkpoint import CHECKPOINT

    differ = demos_differ(run_dir, demos)
    if differ:
        path = Path(run_dir) / CHECKPOINT
        raise BenchError(
            f"trained on other demonstrations in {len(differ)} cell(s) ({', '.join(differ)}) than the ones given "
            "now; restore those demonstrations or use another --out",
            path,
            "extra.demos",
        )


def train_summary(res: Any, console: Console) -> dict[str, Any]:
    """The part of :func:`modp_bench.train.train`'s result that metrics.json reports (resumption announced)."""
    if res.resumed_from:
        console.print(f"resumed from step {res.resumed_from}")
    return {
        "train_s": res.train_s,
        "samples_per_s": res.samples_per_s,
        "final": res.final,
        "resumed_from": res.resumed_from,
    }


def train_policy(
    cfg: RunConfig,
    method_file: Path,
    episodes: dict[tuple[str, str], list],
    base: tuple[torch.nn.Module, Normalizers] | None,
    run_dir: Path,
    device: torch.device,
    console: Console,
    progress: bool = True,
    interface: Any = None,
    unit: str = "training cells",
    make_on_log: Callable[[torch.nn.Module, Any], Callable[[dict[str, Any]], None]] | None = None,
) -> tuple[torch.nn.Module, Normalizers, dict[str, Any]]:
    """Build ``cfg``'s policy on the episodes' dims (on ``base``, a finished base run's policy and normalisers,
    where the method has one) and train it in ``run_dir`` (resuming its checkpoint); returns the policy, the
    normalisers and :func:`train_summary`. ``make_on_log(policy, dataset)`` gives the trainer's ``on_log`` hook."""
    from .data.dataset import ChunkDataset
    from .data.store import cell_fingerprints
    from .train import train

    train_cfg = cfg.train
    val_episodes = cfg.data.val_episodes
    base_policy, base_norm = base if base is not None else (None, None)
    demos = cell_fingerprints(episodes)
    check_resumed_demos(run_dir, demos)
    dataset = ChunkDataset(episodes, int(cfg.model.horizon), val_episodes, base_norm, interface)
    dims = dataset.dims()
    sharing = dataset.sharing()
    policy = build_policy(cfg, dims, base_policy, method_file, console, sharing)
    n_params = sum(p.numel() for p in policy.parameters())
    n_val = sum(len(v) for v in dataset.val_episodes.values())
    per_cell = dataset.per_cell(train_cfg.batch_size, train_cfg.batch_per_cell)
    console.print(
        f"{len(dataset.cells)} {unit}, {sum(dataset.n_samples().values())} training samples ({n_val} episodes "
        f"held out for validation), {n_params / 1e6:.2f}M parameters, {train_cfg.steps} steps x {per_cell} "
        f"samples/cell on {device}"
    )
    res = train(
        policy,
        dataset,
        train_cfg,
        run_dir,
        device=device,
        extra_state=checkpoint_extra(cfg, dims, sharing, demos),
        progress=progress,
        console=console,
        description=f"train {cfg.method}",
        on_log=make_on_log(policy, dataset) if make_on_log is not None else None,
    )
    return policy, dataset.normalizers, {**train_summary(res, console), "demos": demos, "dataset": dataset}


def load_policy_run(
    run_dir: Path, device: torch.device, policy: str | None = None
) -> tuple[torch.nn.Module, Normalizers]:
    """Rebuild a finished run's policy and its normalisers from its checkpoint, which keeps the registered
    policy's name, model section, dims and sharing; with ``policy``, the run must have been trained as it."""
    from .checkpoint import CHECKPOINT, load_checkpoint
    from .policies import build_policy_model

    path = run_dir / CHECKPOINT
    ckpt = load_checkpoint(path, device)
    extra = ckpt.get("extra") or {}
    if not {"policy", "model", "dims"} <= set(extra):
        raise BenchError("not a modp-bench policy checkpoint (no policy, model and dims)", path)
    if policy is not None and extra["policy"] != policy:
        raise BenchError(f"not a {policy} run (policy {extra['policy']!r})", path, "policy")
    model = build_policy_model(str(extra["policy"]), extra["model"], tuple(extra["dims"]), extra.get("sharing"), path)
    model.load_state_dict(ckpt["model"])
    return model.to(device).eval(), Normalizers.from_state_dict(ckpt["normalizers"])


def metrics_tail(
    cells: dict[str, dict[str, Any]],
    avg: tuple[float, float],
    train_info: dict[str, Any],
    eval_s: float,
    env_steps: float,
    **timing_extra: Any,
) -> dict[str, Any]:
    """The keys that close every metrics.json, grid and MetaWorld (docs/architecture.md, "Run folders"): the cells
    without their wall times, the averages ``avg`` (success_once, success_at_end), the last logged training
    losses, ``timing`` (``timing_extra`` after the evaluation speed), provenance and ``"complete": true``."""
    once, end = avg
    return {
        "cells": {k: {kk: vv for kk, vv in v.items() if kk not in ("wall_s", "sim_s")} for k, v in cells.items()},
        "avg_success_once": once,
        "avg_success_at_end": end,
        "final_losses": {k: v for k, v in train_info["final"].items() if k != "lr"},
        "timing": {
            "train_s": round(float(train_info["train_s"]), 2),
            "eval_s": round(float(eval_s), 2),
            "samples_per_s": round(float(train_info["samples_per_s"]), 1),
            "eval_env_steps_per_s": round(env_steps / eval_s, 1) if eval_s > 0 else 0.0,
            **sim_rate(cells, env_steps, eval_s),
            **timing_extra,
            "resumed_from_step": train_info["resumed_from"],
            **({"trained_in": train_info["trained_in"]} if train_info.get("trained_in") else {}),
            "finished": time.strftime("%Y-%m-%dT%H:%M:%S"),
        },
        "provenance": {
            **provenance.collect(),
            **({"demos": train_info["demos"]} if train_info.get("demos") else {}),
        },
        "complete": True,
    }


def sim_rate(cells: dict[str, dict[str, Any]], env_steps: float, eval_s: float) -> dict[str, float]:
    """The simulator's own step rate in this evaluation (steps / seconds inside ``env.reset`` and ``env.step``)
    and the evaluation's rate as a fraction of it (the rest: env construction, the policy, the interface);
    empty where the cells carry no ``sim_s``."""
    sim_s = sum(float(c.get("sim_s", 0.0)) for c in cells.values())
    if sim_s <= 0 or eval_s <= 0:
        return {}
    return {
        "eval_sim_steps_per_s": round(env_steps / sim_s, 1),
        "eval_rate_vs_sim": round(sim_s / eval_s, 3),
    }


def done_line(
    train_info: dict[str, Any], eval_s: float, metrics_path: Path, timing: dict[str, Any] | None = None
) -> str:
    """The last line a run prints (with ``timing``, the evaluation rate beside the simulator's own)."""
    rate = ""
    if timing and timing.get("eval_sim_steps_per_s"):
        rate = (
            f" ({timing['eval_env_steps_per_s']:.0f} env steps/s, {100 * timing['eval_rate_vs_sim']:.0f}% of the "
            f"simulator's {timing['eval_sim_steps_per_s']:.0f} in the same run)"
        )
    return (
        f"train {train_info['train_s']:.0f} s ({train_info['samples_per_s']:.0f} samples/s), eval {eval_s:.0f} s"
        f"{rate}; wrote {metrics_path}"
    )


# -- the run: one sequence, a suite adapter per benchmark ------------------------------------------------------
@dataclass(frozen=True)
class RunRequest:
    """What ``modp-bench run`` was asked for (each suite reads the options it has; the rest are ignored)."""

    method: str
    seed: int = 0
    profile: str = "quick"
    steps: int | None = None
    episodes: int | None = None
    out: Path | None = None
    demos: Path | None = None
    init: Path | None = None
    freeze_trunk: bool = False
    overrides: dict[str, str] = field(default_factory=dict)
    device: str = "auto"
    # grid
    group: str = "cross-domain"
    protocol: str = "canonical"
    splits_dir: Path = Path("splits")
    grid_path: Path | None = None
    # MetaWorld
    tasks: str = "mt21"
    #: the methods whose base runs led here (a ``base_method`` cycle is refused)
    chain: tuple[str, ...] = ()


@dataclass
class RunPlan:
    """A run checked and laid out by its suite before anything is written: the config with the run's record,
    the run folder, the cells to train on and to evaluate, and the suite's own state (``world``: the grid,
    ``interface``: its observation interface)."""

    cfg: RunConfig
    method_file: Path
    run_dir: Path
    train_cells: list[tuple[str, str]]
    eval_cells: list[tuple[str, str]]
    device: torch.device
    title: str
    world: Any = None
    interface: Any = None
    extra: dict[str, Any] = field(default_factory=dict)


class Suite(Protocol):
    """A benchmark the pipeline runs: the grid (:mod:`modp_bench.run`) or MetaWorld
    (:mod:`modp_bench.metaworld_suite.run`)."""

    name: str
    #: what a training cell is called in messages ("training cells", "tasks")
    unit: str
    #: where runs go without ``--out``
    default_runs: Path

    def resolve(self, request: RunRequest) -> tuple[RunConfig, Path]:
        """The typed config of ``request.method`` under this suite, every value checked."""

    def plan(self, request: RunRequest, cfg: RunConfig, method_file: Path) -> RunPlan:
        """Every input checked (splits or tasks, demonstrations, devices) and the run laid out."""

    def run_dir(self, request: RunRequest) -> Path:
        """The run folder of ``request``."""

    def load_episodes(self, plan: RunPlan) -> dict[tuple[str, str], list]:
        """The demonstrations of ``plan.train_cells``."""

    def check_base(self, plan: RunPlan, base_dir: Path) -> None:
        """Refuse a base run that does not fit this run (other tasks, ...)."""

    def before_training(self, plan: RunPlan, episodes: dict, console: Console) -> dict[str, Any]:
        """Anything the suite does before the trainer starts (reusing a sibling's training); returns entries
        for the training summary."""

    def on_log(self, plan: RunPlan) -> Callable[[torch.nn.Module, Any], Callable[[dict[str, Any]], None]] | None:
        """The trainer's ``on_log`` hook factory, or None."""

    def actors(
        self, plan: RunPlan, policy: torch.nn.Module, normalizers: Normalizers, record: list | None
    ) -> Callable[[str, str], Any]:
        """``make(agent, env)``: the trained policy acting in one cell."""

    def evaluate(
        self,
        plan: RunPlan,
        make_actor: Callable[[str, str], Any],
        console: Console,
        progress: bool,
        partial: str | None = None,
    ) -> tuple[dict[str, dict[str, Any]], float]:
        """Every evaluation cell (resuming finished ones from the file ``partial``, else the suite's own); the
        cells' summaries and the evaluation seconds."""

    def load_eval_episodes(self, plan: RunPlan) -> dict[tuple[str, str], list]:
        """Demonstrations of the evaluation cells where there are any (for action errors), else empty."""

    def metrics(
        self, plan: RunPlan, cells: dict[str, dict[str, Any]], train_info: dict[str, Any], eval_s: float
    ) -> dict[str, Any]:
        """metrics.json (its head, then :func:`metrics_tail`)."""

    def print_results(self, console: Console, title: str, cells: dict[str, dict[str, Any]]) -> None:
        """The per-cell table at the end of a run."""

    def collect(self, **options: Any) -> None:
        """``modp-bench collect``: the suite's demonstrations (``cells`` or ``tasks``, ``episodes``, ``workers``,
        ``out``, ``grid_path``; each suite reads its own)."""

    def report(self, runs: Path | None, out: Path | None) -> None:
        """``modp-bench report``: the suite's leaderboard from its run folders."""


def run(suite: Suite, request: RunRequest, console: Console | None = None, progress: bool = True) -> dict[str, Any]:
    """Train ``request.method`` on the suite's training cells and evaluate it: resolve -> check -> base run ->
    write config -> train -> evaluate -> metrics (docs/architecture.md, "Run folders"). Returns metrics.json's
    dict; a complete run is reported and skipped."""
    console = console or Console()
    if not 0 <= int(request.seed) <= MAX_SEED:
        raise BenchError(f"must be in [0, {MAX_SEED}], got {request.seed}", None, "--seed")
    cfg, method_file = suite.resolve(request)
    spec = cfg.spec
    if suite.name not in spec.suites:
        raise BenchError(
            f"policy {cfg.policy!r} runs on the {', '.join(spec.suites)} suite only", method_file, "--method"
        )
    if request.freeze_trunk and request.init is None:
        raise BenchError("--freeze-trunk fixes a pretrained trunk: give --init PATH", None, "--freeze-trunk")
    if request.init is not None and spec.trains and spec.from_base is None:
        from .policies import build_policy_model, trunk_of

        tiny = build_policy_model(cfg.policy, cfg.model, ({"a": 3}, {"e": 3}, {"a": 2}), None, method_file)
        if trunk_of(tiny) is None:
            raise BenchError(f"policy {cfg.policy!r} has no trunk", method_file, "--init")
    check_out_dir(request.out if request.out is not None else suite.default_runs, "--out")
    plan = suite.plan(request, cfg, method_file)
    cfg = plan.cfg
    # before the base run: every key but the base run's identity, which is known once the base run is
    done = check_run_dir(plan.run_dir, _with_saved_base(plan.run_dir, cfg.to_dict()), console)
    if done is not None:
        return done
    base = None
    if cfg.base_method and spec.trains:  # before this run's folder is locked: the base run locks its own
        base, base_dir = _base_run(suite, request, plan, console, progress)
        plan.cfg = cfg = cfg.with_run(base_run=base_identity(base_dir))
    with lock_run_dir(plan.run_dir):
        done = check_run_dir(plan.run_dir, cfg.to_dict(), console)  # another run may have finished it meanwhile
        if done is not None:
            return done
        return _train_and_evaluate(suite, plan, base, console, progress)


def _train_and_evaluate(
    suite: Suite, plan: RunPlan, base: tuple[torch.nn.Module, Normalizers] | None, console: Console, progress: bool
) -> dict[str, Any]:
    """The part of :func:`run` that writes the run folder (under its lock)."""
    cfg, method_file, spec = plan.cfg, plan.method_file, plan.cfg.spec
    episodes = suite.load_episodes(plan) if spec.trains else {}
    write_config(plan.run_dir, cfg.to_dict(), method_file)
    console.print(f"[bold]{cfg.method}[/] {plan.title}: {plan.run_dir}")
    for w in plan.extra.get("warnings", ()):
        console.print(f"[yellow]split warning:[/] {w}")

    record: list | None = None
    policy = None
    train_info: dict[str, Any] = {"train_s": 0.0, "samples_per_s": 0.0, "final": {}, "resumed_from": None}
    if spec.trains:
        reused = suite.before_training(plan, episodes, console)
        on_log = suite.on_log(plan)
        policy, normalizers, train_info = train_policy(
            cfg, method_file, episodes, base, plan.run_dir, plan.device, console, progress, plan.interface,
            unit=suite.unit, make_on_log=on_log,
        )  # fmt: skip
        train_info.update(reused)
        record = [] if hook(policy, "diagnostics") is not None else None
        make_actor = suite.actors(plan, policy, normalizers, record)
    else:
        make_actor = spec.make_actor(plan.world)

    cells, eval_s = suite.evaluate(plan, make_actor, console, progress)
    metrics = suite.metrics(plan, cells, train_info, eval_s)
    if record:
        metrics["diagnostics"] = policy_diagnostics(policy, record)
    variants = hook(policy, "evaluation_variants")
    if variants is not None:
        metrics["mechanism"] = mechanism_check(
            suite, plan, policy, variants(), make_actor, cells, train_info["dataset"], console, progress
        )
    write_metrics(plan.run_dir, metrics)
    if "diagnostics" in metrics:
        from .diagnostics import heatmap_from_metrics

        png = heatmap_from_metrics(plan.run_dir / METRICS)
        d = metrics["diagnostics"]
        console.print(
            f"prototypes over {d['samples']} evaluation inputs ({', '.join(d['cells'])}): agent NMI "
            f"{d['agent_purity']['nmi']:.2f}, env NMI {d['env_purity']['nmi']:.2f}; heatmap {png}"
        )
    if "mechanism" in metrics:
        console.print(mechanism_line(metrics["mechanism"]))
    suite.print_results(console, f"{cfg.method} - {plan.title}", metrics["cells"])
    console.print(done_line(train_info, eval_s, plan.run_dir / METRICS, metrics["timing"]))
    return metrics


def _base_run(
    suite: Suite, request: RunRequest, plan: RunPlan, console: Console, progress: bool
) -> tuple[tuple[torch.nn.Module, Normalizers], Path]:
    """The base run of a method with ``base_method:`` (MoDP's π_base; any other policy continues a run of its
    own policy) and its folder: the finished run of the same suite, group or mode and seed, run first when it is
    not complete, with the same options and the ``--set`` overrides that are not the method's own sections."""
    from .checkpoint import CHECKPOINT

    cfg = plan.cfg
    base_method = str(cfg.base_method)
    if base_method in (*request.chain, request.method):
        cycle = " -> ".join((*request.chain, request.method, base_method))
        raise BenchError(f"base_method cycle ({cycle})", plan.method_file, "base_method")
    base_request = _base_request(request, plan)
    base_dir = suite.run_dir(base_request)
    if complete_metrics(base_dir) is None:
        console.print(f"{cfg.method} needs its base run: running {base_method} first ({base_dir})")
    elif not (base_dir / CHECKPOINT).is_file():  # a run folder committed without its (git-ignored) checkpoint
        raise BenchError(
            f"{cfg.method} continues the weights of the complete {base_method} run in {base_dir}, whose checkpoint "
            f"is not there (checkpoints are not committed): delete {base_dir} to train it again",
            base_dir / CHECKPOINT,
        )
    # a complete base run is checked like any run (its config must be the one these options resolve to)
    run(suite, base_request, console, progress)
    suite.check_base(plan, base_dir)
    return load_policy_run(base_dir, plan.device, policy=cfg.spec.base_policy or cfg.policy), base_dir


def _with_saved_base(run_dir: Path, cfg: dict[str, Any]) -> dict[str, Any]:
    """``cfg`` with the ``base_run`` of the config.yaml already in ``run_dir`` (if any), for the check made before
    the base run has been located."""
    from .grid.config import load_yaml
    from .run_folder import CONFIG

    path = Path(run_dir) / CONFIG
    if "base_run" in cfg or not path.is_file():
        return cfg
    try:
        saved = load_yaml(path)
    except BenchError:
        return cfg  # check_run_dir names the damaged file
    return {**cfg, "base_run": saved["base_run"]} if isinstance(saved, dict) and "base_run" in saved else cfg


def base_identity(base_dir: Path) -> dict[str, str]:
    """What a run records of its base run (``base_run`` in config.yaml): the folder's name under the runs root
    and a digest of its config and its checkpoint's size, so a run is never resumed on another base."""
    import hashlib

    from .checkpoint import CHECKPOINT
    from .run_folder import CONFIG

    digest = hashlib.sha256((base_dir / CONFIG).read_bytes())
    digest.update(str((base_dir / CHECKPOINT).stat().st_size).encode())
    return {"method": base_dir.parent.name, "seed": base_dir.name, "digest": digest.hexdigest()[:16]}


def _base_request(request: RunRequest, plan: RunPlan) -> RunRequest:
    """The request of a run's base run: the same options, ``method = base_method``, without the ``--set``
    overrides of the sections the method's policy owns (``modp.*``)."""
    own = tuple(f"{s}." for s in plan.cfg.spec.sections)
    return dataclasses.replace(
        request,
        method=str(plan.cfg.base_method),
        overrides={k: v for k, v in request.overrides.items() if not k.startswith(own)} if own else request.overrides,
        chain=(*request.chain, request.method),
    )


def policy_diagnostics(policy: torch.nn.Module, record: list) -> dict[str, Any]:
    """The policy's ``diagnostics`` hook over the inputs recorded during evaluation, in batches of one cell
    each. Cells whose evaluation was resumed from a partial file were not rerun and so contribute nothing;
    ``cells`` lists those that did."""
    from .grid.config import cell_key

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


# -- the mechanism check: a policy evaluated again under its variants (MoDP's routings) -------------------------
def _success_summary(cells: dict[str, dict[str, Any]]) -> dict[str, Any]:
    from .stats import wilson_interval

    k = sum(int(c["successes_once"]) for c in cells.values())
    n = sum(int(c["episodes"]) for c in cells.values())
    lo, hi = wilson_interval(k, n) if n else (0.0, 0.0)
    return {
        "successes": k,
        "episodes": n,
        "success": k / n if n else 0.0,
        "ci95": [round(lo, 4), round(hi, 4)],
        "cells": {key: int(c["successes_once"]) for key, c in cells.items()},
    }


def _action_loss(policy: torch.nn.Module, batches: list[dict], device: torch.device) -> float | None:
    """The imitation part of ``compute_loss`` (``logs["action_loss"]``, else the loss) on fixed batches."""
    from .data.dataset import to_device

    if not batches:
        return None
    was_training = policy.training
    policy.eval()
    try:
        with torch.no_grad():
            loss, logs = policy.compute_loss(to_device(batches, device))
    finally:
        policy.train(was_training)
    return float(logs.get("action_loss", float(loss)))


def mechanism_check(
    suite: Suite,
    plan: RunPlan,
    policy: torch.nn.Module,
    variants: dict[str, Any],
    make_actor: Callable[[str, str], Any],
    cells: dict[str, dict[str, Any]],
    dataset: Any,
    console: Console,
    progress: bool,
) -> dict[str, Any]:
    """Success and action error of the run under its learned behaviour and under each of the policy's
    ``evaluation_variants`` (MoDP: uniform routing over all pairs, another training cell's routing), on the
    evaluation cells (resumable: one partial file per variant) and on the training cells' validation batches;
    ``routing_acts`` says whether the learned success lies outside the uniform one's 95% interval and vice versa
    (docs/method.md, "The mechanism check")."""
    from .data.dataset import ChunkDataset

    train_val = dataset.val_batches()
    heldout_val: list[dict] = []
    eval_episodes = suite.load_eval_episodes(plan)
    if eval_episodes:
        try:
            heldout_val = ChunkDataset(
                eval_episodes, int(plan.cfg.model.horizon), 2, dataset.normalizers, plan.interface
            ).val_batches()
        except KeyError:  # a cell the normalisers do not know
            heldout_val = []
    out: dict[str, Any] = {
        "learned": {
            **_success_summary(cells),
            "action_loss_train": _action_loss(policy, train_val, plan.device),
            "action_loss_eval_cells": _action_loss(policy, heldout_val, plan.device),
        }
    }
    diag = hook(policy, "diagnostics")
    if diag is not None and train_val:
        batches = [(b["agent"], b["env"], b["agent_obs"], b["env_obs"]) for b in train_val]
        with torch.inference_mode():
            out["diagnostics_train"] = diag([(a, e, x.to(plan.device), y.to(plan.device)) for a, e, x, y in batches])
    for name, ctx in variants.items():
        console.print(f"mechanism check: evaluating under {name} routing")
        with ctx:
            v_cells, _ = suite.evaluate(plan, make_actor, console, progress, partial=f"eval_cells_{name}.json")
            out[name] = {
                **_success_summary(v_cells),
                "action_loss_train": _action_loss(policy, train_val, plan.device),
                "action_loss_eval_cells": _action_loss(policy, heldout_val, plan.device),
            }
    info = hook(policy, "variant_info")
    if info is not None:
        out["variant_info"] = info()
    if "uniform" in out:
        a, b = out["learned"]["ci95"], out["uniform"]["ci95"]
        out["routing_acts"] = bool(a[0] > b[1] or b[0] > a[1])
    return out


def mechanism_line(mech: dict[str, Any]) -> str:
    """One line of the mechanism check for the end of a run."""
    parts = [f"{k} {v['success']:.2f} [{v['ci95'][0]:.2f}, {v['ci95'][1]:.2f}]" for k, v in mech.items()
             if isinstance(v, dict) and "ci95" in v]  # fmt: skip
    verdict = ""
    if "routing_acts" in mech:
        verdict = "; routing acts" if mech["routing_acts"] else "; routing does nothing (learned = uniform)"
    return "mechanism check, success on the evaluation cells: " + ", ".join(parts) + verdict
