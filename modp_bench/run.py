"""``modp-bench run``: resolve a method's config, train it on a split's training cells, evaluate it on the
held-out cells, write the run folder (docs/architecture.md, "Run folders").

``results/runs/<protocol>/<group>/<method>/seed<k>/`` holds ``config.yaml`` (the resolved config, written
first), ``train_log.csv``, ``checkpoint.pt``, ``eval_cells.json`` (cells evaluated so far) and, last,
``metrics.json`` with ``"complete": true``. A complete run is reported and skipped; a partial one resumes
(training from its checkpoint, evaluation from its last finished cell). A folder holding a different config is
an error: nothing is overwritten.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
import yaml
from rich.console import Console

from . import provenance
from .data.normalize import Normalizers
from .errors import BenchError
from .grid.config import Grid, cell_key, load_grid
from .methods import check_config, resolve_method

Cell = tuple[str, str]
CONFIG = "config.yaml"
METRICS = "metrics.json"
DEFAULT_RUNS = Path("results/runs")
DEFAULT_DEMOS = Path("data/demos")
#: Config entries that locate inputs but do not change the run (moving the demos folder is fine).
_LOCATION_KEYS = ("demos", "device")


# -- small helpers --------------------------------------------------------------------------------------------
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


def run_dir_of(out: Path, protocol: str, group: str, method: str, seed: int) -> Path:
    return Path(out) / protocol / group / method / f"seed{seed}"


def _diff(a: Any, b: Any, prefix: str = "") -> str | None:
    """The first key path where ``a`` and ``b`` differ."""
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b), key=str):
            if k not in a or k not in b:
                return f"{prefix}{k}"
            d = _diff(a[k], b[k], f"{prefix}{k}.")
            if d:
                return d
        return None
    return None if a == b else prefix.rstrip(".") or "(root)"


def _comparable(cfg: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in cfg.items() if k not in _LOCATION_KEYS}


# -- the run folder (shared with metaworld_suite/run.py) --------------------------------------------------------
def check_saved_config(run_dir: Path, cfg: dict[str, Any], differs: Callable[[dict, dict], str | None] = _diff) -> None:
    """An existing ``config.yaml`` in ``run_dir`` must hold ``cfg`` (location keys aside), else BenchError naming
    the first key that differs (``differs(saved, cfg)``, by default the full key path)."""
    cfg_path = run_dir / CONFIG
    if not cfg_path.exists():
        return
    if {p.name for p in run_dir.iterdir()} <= {CONFIG, "run.log"}:
        return  # a config that never trained or evaluated (e.g. a run that failed early) does not block a retry
    try:
        saved = yaml.safe_load(cfg_path.read_text()) or {}
    except yaml.YAMLError:
        raise BenchError("unreadable config.yaml in an existing run folder", cfg_path) from None
    here = json.loads(json.dumps(_comparable(cfg)))
    diff = differs(_comparable(saved), here)
    if diff:
        raise BenchError(
            f"this run folder holds a different config ({diff!r} differs); use another --out or delete the "
            "folder to start over",
            cfg_path,
            diff,
        )


def complete_metrics(run_dir: Path) -> dict[str, Any] | None:
    """The metrics of a finished run (``metrics.json`` with ``"complete": true``), else None."""
    metrics_path = run_dir / METRICS
    if not metrics_path.exists():
        return None
    try:
        metrics = json.loads(metrics_path.read_text())
    except json.JSONDecodeError:
        return None
    return metrics if metrics.get("complete") else None


def write_config(run_dir: Path, cfg: dict[str, Any], method_file: Path) -> None:
    """``config.yaml``, the first file of a run folder: the resolved config under a line naming the command."""
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / CONFIG).write_text(
        f"# Resolved config of `{provenance.command_line()}` (method file {method_file.name}).\n"
        + yaml.safe_dump(cfg, sort_keys=False)
    )


def write_metrics(run_dir: Path, metrics: dict[str, Any]) -> Path:
    """``metrics.json``, the last file of a run folder (written atomically: its presence marks the run done)."""
    tmp = run_dir / (METRICS + ".tmp")
    tmp.write_text(json.dumps(metrics, indent=1) + "\n")
    os.replace(tmp, run_dir / METRICS)
    return run_dir / METRICS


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
def build_hpt(model: dict[str, Any], dims: tuple[dict, dict, dict], file: Path | None = None, sharing=None):
    """An HPT policy (:func:`modp_bench.policies.build_policy_model`)."""
    from .policies import build_policy_model

    return build_policy_model("hpt", model, dims, sharing, file)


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


def policy_actor_factory(
    policy: torch.nn.Module,
    normalizers: Normalizers,
    device: torch.device,
    record: list | None = None,
    interface: Any = None,
):
    """Actors for :func:`evaluate`; with ``record``, each appends the normalised inputs it sees (capped)."""
    from .evaluate import PolicyActor

    def make(agent: str, env: str):
        try:
            return PolicyActor(policy, normalizers, agent, env, device, record=record, interface=interface)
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
    if init is not None:
        if not Path(init).exists():
            raise BenchError("file not found", init, "--init")
        from .train import load_checkpoint

        if not trunk_state_from(load_checkpoint(init))[0]:  # read before anything is written
            raise BenchError("no trunk weights found (expected HPT 'trunk.blocks.*' or a modp-bench checkpoint)", init)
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
    done = _check_run_dir(run_dir, cfg, console)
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
        make_actor = policy_actor_factory(policy, normalizers, dev, record, interface)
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


def _check_run_dir(run_dir: Path, cfg: dict[str, Any], console: Console) -> dict[str, Any] | None:
    """A complete run with this config -> its metrics (skipped); a different config -> BenchError."""
    check_saved_config(run_dir, cfg)
    metrics = complete_metrics(run_dir)
    if metrics is not None:
        from .evaluate import results_table

        console.print(results_table(f"{cfg['method']} (already complete)", metrics.get("cells", {})))
        console.print(f"already complete: {run_dir} (skipped; delete the folder to rerun)")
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
    from .data.dataset import ChunkDataset
    from .train import TrainConfig, train

    train_cfg = TrainConfig.from_dict(cfg["train"], str(method_file))
    episodes = load_demos(demos, training_cells(cfg, split), grid, base_args["grid_path"], interface)
    base = None
    normalizers = None
    if cfg["policy"] == "modp":
        base, normalizers = _modp_base(cfg, demos, out, console, progress, base_args)
    horizon = int(cfg["model"]["horizon"])
    from .sections import DataConfig, typed_section

    val_episodes = typed_section(DataConfig, cfg.get("data"), method_file, "data").val_episodes
    dataset = ChunkDataset(episodes, horizon, val_episodes, normalizers, interface)
    dims = dataset.dims()
    sharing = dataset.sharing()
    policy = build_policy(cfg, dims, base, method_file, console, sharing)
    n_params = sum(p.numel() for p in policy.parameters())
    per_cell = dataset.per_cell(train_cfg.batch_size, train_cfg.batch_per_cell)
    console.print(
        f"{len(dataset.cells)} training cells, {sum(dataset.n_samples().values())} samples, "
        f"{n_params / 1e6:.2f}M parameters, {train_cfg.steps} steps x {per_cell} samples/cell on {dev}"
    )
    extra = checkpoint_extra(cfg, dims, sharing)
    res = train(policy, dataset, train_cfg, run_dir, device=dev, extra_state=extra, progress=progress, console=console)
    return policy, dataset.normalizers, train_summary(res, console)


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
    column; the masks still follow Eq. 12). Grid and MetaWorld runs."""
    from .policies import build_policy_model
    from .train import seed_everything

    seed_everything(int(cfg["seed"]))
    if cfg["policy"] != "modp":
        policy = build_policy_model(cfg["policy"], cfg["model"], dims, sharing, method_file)
        if cfg["init"] is not None:
            if cfg["policy"] != "hpt":
                raise BenchError(f"--init loads an HPT trunk; policy {cfg['policy']!r} has none", None, "--init")
            load_pretrained_trunk(policy, Path(cfg["init"]), console)
        trunk = getattr(policy, "trunk", None)
    else:
        policy = _modp_from_base(base, cfg, method_file)
        trunk = policy.base.trunk
    if cfg["freeze_trunk"]:
        if trunk is None:
            raise BenchError(f"policy {cfg['policy']!r} has no trunk to freeze", None, "--freeze-trunk")
        for p in trunk.parameters():
            p.requires_grad_(False)
    return policy


def checkpoint_extra(cfg: dict[str, Any], dims: tuple[dict, dict, dict], sharing: dict | None = None) -> dict[str, Any]:
    """What a checkpoint keeps besides the weights so that :func:`load_hpt_run` can rebuild the policy."""
    extra = {"model": dict(cfg["model"]), "dims": [dict(d) for d in dims], "policy": cfg["policy"]}
    if sharing is not None:
        extra["sharing"] = sharing
    return extra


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


def load_hpt_run(run_dir: Path, device: torch.device) -> tuple[torch.nn.Module, Normalizers]:
    """Rebuild a trained HPT policy and its normalisers from a run folder's checkpoint."""
    from .train import CHECKPOINT, load_checkpoint

    ckpt = load_checkpoint(run_dir / CHECKPOINT, device)
    extra = ckpt.get("extra") or {}
    if extra.get("policy") != "hpt":
        raise BenchError(f"not an HPT checkpoint (policy {extra.get('policy')!r})", run_dir / CHECKPOINT)
    policy = build_hpt(extra["model"], tuple(extra["dims"]), run_dir / CHECKPOINT, extra.get("sharing"))
    policy.load_state_dict(ckpt["model"])
    return policy.to(device).eval(), Normalizers.from_state_dict(ckpt["normalizers"])


def _modp_base(
    cfg: dict[str, Any],
    demos: Path,
    out: Path,
    console: Console,
    progress: bool,
    base_args: dict[str, Any],
) -> tuple[torch.nn.Module, Normalizers]:
    """π_base for MoDP: the HPT run of the same protocol / group / seed (run first if not complete).

    The base run gets the same ``--steps``, ``--init``, ``--freeze-trunk`` and the ``--set`` overrides that are
    not MoDP's own (``modp.*``), so ``modp-bench run --method hpt`` with those options finds it complete."""
    base_method = str(cfg.get("base_method", "hpt"))
    base_dir = run_dir_of(out, cfg["protocol"], cfg["group"], base_method, int(cfg["seed"]))
    if not (base_dir / METRICS).exists():
        console.print(f"MoDP needs its HPT base run: running {base_method} first ({base_dir})")
        run_cmd(
            method=base_method,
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
    return load_hpt_run(base_dir, torch.device(cfg["device"]))


def _modp_from_base(base: torch.nn.Module, cfg: dict[str, Any], method_file: Path) -> torch.nn.Module:
    """``MoDPPolicy.from_base(base, cfg["modp"], source)`` (docs/architecture.md, "Policies")."""
    try:
        from .models.modp import MoDPPolicy
    except ImportError as exc:
        raise BenchError(f"MoDP is not available in this checkout ({exc})", None, "--method") from None
    return MoDPPolicy.from_base(base, cfg.get("modp") or {}, source=str(method_file))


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
            "finished": time.strftime("%Y-%m-%dT%H:%M:%S"),
        },
        "provenance": provenance.collect(),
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
