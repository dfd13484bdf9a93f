"""The run pipeline both suites share (docs/architecture.md, "Run folders"): building a registered policy
(:mod:`modp_bench.policies`; MoDP on its base run; ``--init``'s pretrained trunk), training it on a dataset of
cells, loading a finished run back, and the keys that close every metrics.json. The run folder itself is
:mod:`modp_bench.run_folder`.

A suite is an adapter over this module: the grid (:mod:`modp_bench.run`: splits, ManiSkill cells, the lockstep
harness) and MetaWorld (:mod:`modp_bench.metaworld_suite.run`: tasks, its env). Each gives the episodes of its
cells, runs its base run when one is missing, evaluates, and writes the head of its metrics.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from rich.console import Console

from . import provenance
from .data.normalize import Normalizers
from .errors import BenchError
from .run_folder import complete_metrics, demos_differ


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
    from .train import CHECKPOINT_FORMAT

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
    from .train import load_checkpoint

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


def check_init(init: Path | None) -> None:
    """``--init PATH`` exists and holds trunk weights (read before anything is written)."""
    if init is None:
        return
    if not Path(init).is_file():
        raise BenchError("file not found", init, "--init")
    from .train import load_checkpoint

    if not trunk_state_from(load_checkpoint(init))[0]:
        raise BenchError("no trunk weights found (expected HPT 'trunk.blocks.*' or a modp-bench checkpoint)", init)


def build_policy(
    cfg: dict[str, Any],
    dims: tuple[dict, dict, dict],
    base: torch.nn.Module | None,
    method_file: Path,
    console: Console,
    sharing: dict | None = None,
) -> torch.nn.Module:
    """The policy to train, built right after seeding every RNG with ``cfg["seed"]``: a registered policy
    (:mod:`modp_bench.policies`; HPT with ``--init``'s pretrained trunk) or MoDP on π_base ``base``.
    ``--freeze-trunk`` fixes the trunk's weights; inside MoDP those of π_base's trunk (the paper's "finetune"
    column; the masks still follow Eq. 12)."""
    from .policies import build_policy_model
    from .train import seed_everything

    seed_everything(int(cfg["seed"]))
    if cfg["policy"] != "modp":
        policy = build_policy_model(cfg["policy"], cfg["model"], dims, sharing, method_file)
        if base is not None:
            continue_base(policy, base, method_file)
        if cfg["init"] is not None:
            if cfg["policy"] != "hpt":
                raise BenchError(f"--init loads an HPT trunk; policy {cfg['policy']!r} has none", None, "--init")
            load_pretrained_trunk(policy, Path(cfg["init"]), console)
        trunk = getattr(policy, "trunk", None)
    else:
        policy = modp_from_base(base, cfg, method_file)
        trunk = policy.base.trunk
    if cfg["freeze_trunk"]:
        if trunk is None:
            raise BenchError(f"policy {cfg['policy']!r} has no trunk to freeze", None, "--freeze-trunk")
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
    cfg: dict[str, Any], dims: tuple[dict, dict, dict], sharing: dict | None = None, demos: dict | None = None
) -> dict[str, Any]:
    """What a checkpoint keeps besides the weights so that :func:`load_policy_run` can rebuild the policy, and
    the fingerprints of the demonstrations it is trained on (``demos``, checked on resume)."""
    extra = {"model": dict(cfg["model"]), "dims": [dict(d) for d in dims], "policy": cfg["policy"]}
    if sharing is not None:
        extra["sharing"] = sharing
    if demos is not None:
        extra["demos"] = dict(demos)
    return extra


def check_resumed_demos(run_dir: Path, demos: dict[str, str]) -> None:
    """Refuse to resume a checkpoint trained on other demonstrations than ``demos``: its policy would be a
    mixture of two collections that no metrics.json could name."""
    from .train import CHECKPOINT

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
    cfg: dict[str, Any],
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
    from .sections import DataConfig, typed_section
    from .train import TrainConfig, train

    train_cfg = TrainConfig.from_dict(cfg["train"], str(method_file))
    val_episodes = typed_section(DataConfig, cfg.get("data"), method_file, "data").val_episodes
    base_policy, base_norm = base if base is not None else (None, None)
    demos = cell_fingerprints(episodes)
    check_resumed_demos(run_dir, demos)
    dataset = ChunkDataset(episodes, int(cfg["model"]["horizon"]), val_episodes, base_norm, interface)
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
        description=f"train {cfg['method']}",
        on_log=make_on_log(policy, dataset) if make_on_log is not None else None,
    )
    return policy, dataset.normalizers, {**train_summary(res, console), "demos": demos}


def base_run(
    cfg: dict[str, Any], base_dir: Path, run_missing: Callable[[], Any], console: Console
) -> tuple[torch.nn.Module, Normalizers]:
    """The base run of a method with ``base_method:`` (MoDP's π_base, an HPT run; any other policy continues a
    run of its own policy): the finished run in ``base_dir``, run first by ``run_missing()`` (the suite's own
    ``run`` with the same options) when it is not complete."""
    if complete_metrics(base_dir) is None:
        console.print(f"{cfg['method']} needs its base run: running {cfg['base_method']} first ({base_dir})")
        run_missing()
    policy = "hpt" if cfg["policy"] == "modp" else str(cfg["policy"])
    return load_policy_run(base_dir, torch.device(cfg["device"]), policy=policy)


def load_policy_run(
    run_dir: Path, device: torch.device, policy: str | None = None
) -> tuple[torch.nn.Module, Normalizers]:
    """Rebuild a finished run's policy and its normalisers from its checkpoint, which keeps the registered
    policy's name, model section, dims and sharing; with ``policy``, the run must have been trained as it."""
    from .policies import build_policy_model
    from .train import CHECKPOINT, load_checkpoint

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


def modp_from_base(base: torch.nn.Module | None, cfg: dict[str, Any], method_file: Path) -> torch.nn.Module:
    """``MoDPPolicy.from_base(base, cfg["modp"], source)`` (docs/architecture.md, "Policies")."""
    if base is None:
        raise BenchError(
            "policy modp builds on a finished HPT run: name it with base_method:", method_file, "base_method"
        )
    try:
        from .models.modp import MoDPPolicy
    except ImportError as exc:
        raise BenchError(f"MoDP is not available in this checkout ({exc})", None, "--method") from None
    return MoDPPolicy.from_base(base, cfg.get("modp") or {}, source=str(method_file))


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
