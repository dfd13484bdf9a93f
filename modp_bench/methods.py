"""The method registry: one YAML per method in ``baselines/`` (``hpt``, ``modp``, ablations, ``expert``,
``oracle``), loaded with ``yaml.safe_load`` and resolved into the config a run folder records as config.yaml.

A method file (docs/training.md, "Method files")::

    method: hpt              # must equal the file name
    policy: hpt              # hpt | mlp | modp | expert or a plugin's policy (modp_bench/policies.py)
    plugin: my_policy.py     # optional: a Python file beside this YAML that registers its policy (docs/plugins.md)
    interface: shared        # observation / action interface (modp_bench/interface.py): per-agent | shared | proprio
    extends: hpt             # optional: deep-merge this file over another method's file (own model_sizes replace)
    base_method: hpt         # optional: the finished run this method builds on (MoDP's pi_base; any other
                             # policy continues training that run's weights)
    steps_of: modp           # optional: train.steps so that this method's weights see as many steps as modp's
    train_on_test: false     # oracle: add the held-out cells to the training cells
    model_size: default      # a key of model_sizes
    model_sizes: {default: {...ModelConfig fields...}, small: {...}}
    train: {...TrainConfig fields...}
    data: {val_episodes: 2}
    eval: {episodes: 30, stop_at_success: false, cells: all}
    profiles: {quick: {...any of the above...}, paper: {...}}
    suites: {metaworld: {train.steps: 500}}  # optional: per suite, dotted keys applied over that suite's recipe
                                             # and under --set (a suite that pins its own recipe reads them)

Method files are looked up in the folders of ``$MODP_BASELINES`` (``os.pathsep``-separated), then in
``baselines/``; ``extends`` follows the same path. Resolution order: the file (after ``extends``) <
``profiles[profile]`` < ``--steps`` / ``--episodes`` <
``--set SECTION.KEY=VALUE`` (typed by the existing value; unknown keys are errors).
"""

from __future__ import annotations

import copy
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .errors import BenchError
from .grid.config import load_yaml, parse_yaml

if TYPE_CHECKING:
    from .config import RunConfig

#: The packaged method files: modp_bench/baselines, a link to the top-level baselines/ in a checkout (where this
#: resolves to it) and a copy in an installed wheel.
BASELINES_DIR = (Path(__file__).parent / "baselines").resolve()
#: Keys of a method file that are not part of the resolved config.
_META = ("profiles", "model_sizes", "extends", "description", "steps_of", "suites")
#: The suites a method file's ``suites:`` section may name (``suites.SUITES``; kept here, as suites imports the
#: adapters that import this module).
SUITE_SECTIONS = ("grid", "metaworld")


def method_dirs(baselines: Path | None = None) -> list[Path]:
    """Where method files are looked up, first match wins: ``baselines`` if given, else the folders of
    ``$MODP_BASELINES``, then the packaged ``baselines/``."""
    if baselines is not None:
        return [Path(baselines), BASELINES_DIR]
    extra = [Path(p) for p in os.environ.get("MODP_BASELINES", "").split(os.pathsep) if p]
    return [*extra, BASELINES_DIR]


def known_methods(baselines: Path | None = None) -> list[str]:
    return sorted({p.stem for d in method_dirs(baselines) for p in d.glob("*.yaml")})


def find_method_file(name: str, baselines: Path | None = None) -> Path:
    for d in method_dirs(baselines):
        if (d / f"{name}.yaml").exists():
            return d / f"{name}.yaml"
    known = known_methods(baselines)
    where = os.pathsep.join(str(d) for d in method_dirs(baselines))
    raise BenchError(f"unknown method {name!r} (known: {', '.join(known) or 'none'})", where, "--method")


_LOADED_PLUGINS: dict[Path, Any] = {}


def load_plugin(method_file: Path, plugin: Any) -> None:
    """Import the method's ``plugin:`` file (relative to the method file) once per process, so that it
    registers its policy with :func:`modp_bench.policies.register_policy`."""
    import importlib.util

    if not isinstance(plugin, str) or not plugin.endswith(".py"):
        raise BenchError(f"expected the name of a .py file, got {plugin!r}", method_file, "plugin")
    path = (method_file.parent / plugin).resolve()
    if path in _LOADED_PLUGINS:
        return
    if not path.is_file():
        raise BenchError(f"plugin file {path} not found", method_file, "plugin")
    spec = importlib.util.spec_from_file_location(f"modp_bench_plugin_{path.stem}", path)
    module = importlib.util.module_from_spec(spec)
    try:
        spec.loader.exec_module(module)
    except Exception as exc:  # a user's file: any error is theirs to fix, in one line
        raise BenchError(f"importing {path} failed: {type(exc).__name__}: {exc}", method_file, "plugin") from None
    _LOADED_PLUGINS[path] = module


def deep_merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """``over`` merged into a copy of ``base``; mappings merge recursively, anything else replaces."""
    out = copy.deepcopy(base)
    for k, v in over.items():
        out[k] = deep_merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else copy.deepcopy(v)
    return out


def load_method(name: str, baselines: Path | None = None, _chain: tuple[str, ...] = ()) -> tuple[dict, Path]:
    """The method file ``baselines/<name>.yaml`` with ``extends`` applied, and its path."""
    path = find_method_file(name, baselines)
    raw = load_yaml(path)
    if not isinstance(raw, dict):
        raise BenchError("a method file must be a mapping", path)
    if raw.get("method") != name:
        raise BenchError(f"expected {name!r} (the file name), got {raw.get('method')!r}", path, "method")
    own_plugin = raw.get("plugin")  # relative to this file; a parent's plugin was loaded with the parent
    parent = raw.get("extends")
    if parent:
        if parent in _chain or parent == name:
            raise BenchError(f"circular extends ({' -> '.join((*_chain, name, parent))})", path, "extends")
        base, _ = load_method(str(parent), baselines, (*_chain, name))
        base.pop("description", None)
        if "model_sizes" in raw:  # a file's own model sizes replace the parent's (its policy may differ)
            base.pop("model_sizes", None)
        raw = deep_merge(base, {k: v for k, v in raw.items() if k != "extends"})
    if own_plugin is not None:
        load_plugin(path, own_plugin)
    from .policies import registered_policies

    known = registered_policies()
    if raw.get("policy") not in known:
        raise BenchError(f"expected one of {', '.join(known)}, got {raw.get('policy')!r}", path, "policy")
    return raw, path


def suite_overrides(name: str, suite: str, baselines: Path | None = None) -> dict[str, str]:
    """The method file's ``suites.<suite>`` section (after ``extends``) as ``--set``-style overrides: dotted keys to
    their values as text, typed later like any ``--set``. Every suite named must be a known one."""
    raw, path = load_method(name, baselines)
    sections = raw.get("suites")
    if sections is None:
        return {}
    if not isinstance(sections, dict):
        raise BenchError(f"expected a mapping of suite -> {{key: value}}, got {sections!r}", path, "suites")
    for key, sec in sections.items():
        if key not in SUITE_SECTIONS:
            raise BenchError(f"unknown suite (known: {', '.join(SUITE_SECTIONS)})", path, f"suites.{key}")
        if not isinstance(sec, dict) or not all(isinstance(v, (int, float, str, bool)) for v in sec.values()):
            raise BenchError("expected a mapping of dotted keys to values", path, f"suites.{key}")
    own = sections.get(suite) or {}
    return {str(k): (str(v).lower() if isinstance(v, bool) else str(v)) for k, v in own.items()}


def check_steps_of_in_suite(name: str, suite: str) -> None:
    """``steps_of: OTHER`` counts OTHER's steps (and its ``base_method`` chain's) as the grid resolves them, not
    their ``suites.<suite>`` sections: where one of them sets ``train.steps`` there, the count would be wrong, so
    the method is refused in that suite."""
    raw, path = load_method(name)
    other = raw.get("steps_of")
    seen: set[str] = set()
    while isinstance(other, str) and other not in seen:
        seen.add(other)
        if "train.steps" in suite_overrides(other, suite):
            raise BenchError(
                f"{other!r} sets train.steps in its suites.{suite} section, which steps_of does not count; "
                f"give this method its {suite} steps in its own suites.{suite} section",
                path,
                "steps_of",
            )
        other = load_method(other)[0].get("base_method")


def parse_value(text: str, current: Any, file: Path, key: str) -> Any:
    """``text`` typed like ``current`` (the value the YAML already has at ``key``)."""
    try:
        value = parse_yaml(text, file, f"--set {key}")
    except BenchError as exc:
        if not exc.message.startswith("malformed YAML"):  # too deep or an alias bomb: not a plain string either
            raise
        value = text
    if isinstance(value, str) and isinstance(current, (int, float)) and not isinstance(current, bool):
        try:  # YAML 1.1 reads "1e-4" as a string
            value = float(text)
        except ValueError:
            pass
    if current is None or isinstance(current, str):
        return text if isinstance(current, str) else value
    if isinstance(current, bool):
        if isinstance(value, bool):
            return value
    elif isinstance(current, int):
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        if isinstance(value, float) and value.is_integer():
            return int(value)
    elif isinstance(current, float):
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
    elif isinstance(current, list):
        if isinstance(value, list):
            return value
    elif isinstance(current, dict):
        if isinstance(value, dict):
            return value
    raise BenchError(f"expected {type(current).__name__}, got {text!r}", file, f"--set {key}")


def set_key(cfg: dict[str, Any], key: str, text: str, file: Path) -> None:
    parts = key.split(".")
    node: Any = cfg
    for i, p in enumerate(parts):
        if not isinstance(node, dict) or p not in node:
            where = ".".join(parts[: i + 1])
            known = ", ".join(sorted(node)) if isinstance(node, dict) else "none"
            raise BenchError(f"unknown config key {where!r} (known here: {known})", file, f"--set {key}")
        if i == len(parts) - 1:
            node[p] = parse_value(text, node[p], file, key)
        node = node[p]


def resolve_method(
    name: str,
    profile: str,
    steps: int | None = None,
    episodes: int | None = None,
    overrides: dict[str, str] | None = None,
    baselines: Path | None = None,
    _resolving: tuple[str, ...] = (),
) -> tuple[dict[str, Any], Path]:
    """The resolved config of ``name`` under ``profile`` (see the module docstring) and the method file's path."""
    raw, path = load_method(name, baselines)
    profiles = raw.get("profiles") or {}
    if profiles and profile not in profiles:
        raise BenchError(f"unknown profile {profile!r} (known: {', '.join(profiles)})", path, "--profile")
    cfg = deep_merge(raw, profiles.get(profile, {}))
    sizes = cfg.get("model_sizes") or {}
    for k in _META:
        cfg.pop(k, None)
    cfg["profile"] = profile
    overrides = dict(overrides or {})
    if "model_size" in overrides:
        set_key(cfg, "model_size", overrides.pop("model_size"), path)
    from .policies import get_policy_spec

    if get_policy_spec(str(cfg.get("policy")), path).trains:
        size = cfg.get("model_size")
        if size not in sizes:
            raise BenchError(f"unknown model size {size!r} (known: {', '.join(sizes)})", path, "model_size")
        cfg["model"] = deep_merge(sizes[size], cfg.get("model") or {})
    if steps is not None:
        if steps <= 0:
            raise BenchError("must be positive", None, "--steps")
        cfg.setdefault("train", {})["steps"] = int(steps)
    if episodes is not None:
        if episodes <= 0:
            raise BenchError("must be positive", None, "--episodes")
        cfg.setdefault("eval", {})["episodes"] = int(episodes)
    _fill_defaults(cfg, path)
    for key, text in overrides.items():
        set_key(cfg, key, text, path)
    if raw.get("steps_of"):
        if not isinstance(raw["steps_of"], str):
            raise BenchError(f"expected a method name, got {raw['steps_of']!r}", path, "steps_of")
        if name in _resolving:
            raise BenchError(f"steps_of / base_method cycle ({' -> '.join((*_resolving, name))})", path, "steps_of")
        chain = (*_resolving, name)
        cfg.setdefault("train", {})["steps"] = _steps_of(raw["steps_of"], name, profile, steps, overrides, path, chain)
    return cfg, path


def _fill_defaults(cfg: dict[str, Any], file: Path) -> None:
    """Every section of the config with its dataclass's defaults for the keys the method file leaves out, so that
    ``--set`` reaches every field (typed by its default) and config.yaml shows what the run used."""
    import dataclasses

    from .config import DataConfig, EvalConfig, TrainConfig
    from .policies import get_policy_spec

    spec = get_policy_spec(str(cfg.get("policy")), file)
    sections: dict[str, type] = {"data": DataConfig, "eval": EvalConfig, **spec.sections}
    if spec.trains:
        sections.update(train=TrainConfig, model=spec.model_spec().config_cls)
    for name, cls in sections.items():
        given = cfg.get(name)
        if given is not None and not isinstance(given, dict):
            continue  # the loader names it
        defaults = {f.name: f.default for f in dataclasses.fields(cls) if f.default is not dataclasses.MISSING}
        cfg[name] = {**defaults, **(given or {})}


def _steps_of(
    other: str,
    name: str,
    profile: str,
    steps: int | None,
    overrides: dict[str, str],
    file: Path,
    chain: tuple[str, ...] = (),
) -> int:
    """``steps_of: OTHER``: this method's ``train.steps`` such that its weights see as many optimiser steps in all
    as OTHER's do (OTHER's own plus its ``base_method`` chain's: MoDP's π_base + fine-tuning), less the steps its
    own ``base_method`` chain gives it, under the same profile, ``--steps`` and ``--set`` options. Continuing
    π_base, ``hpt-equal-steps`` gets MoDP's 2500 on the quick profile; from scratch it would get 2500 + 2500
    (docs/method.md, "Equal compute")."""
    if other == name:
        raise BenchError("a method cannot take its steps from itself", file, "steps_of")
    mine = {k: v for k, v in overrides.items() if k.split(".")[0] in ("train", "model", "model_size")}
    total = _chain_steps(other, profile, steps, mine, file, chain)
    raw, _ = load_method(name)
    base = (deep_merge(raw, (raw.get("profiles") or {}).get(profile, {}))).get("base_method")
    own = total - (_chain_steps(str(base), profile, steps, mine, file, chain) if base else 0)
    if own <= 0:
        raise BenchError(f"{other!r} trains no more steps than this method's base run ({total})", file, "steps_of")
    return own


def _chain_steps(
    name: str, profile: str, steps: int | None, overrides: dict[str, str], file: Path, chain: tuple[str, ...] = ()
) -> int:
    """The optimiser steps ``name``'s weights see: its own plus its ``base_method`` chain's."""
    total, seen = 0, {name}
    cfg, _ = resolve_method(name, profile, steps, None, overrides, _resolving=chain)
    while True:
        total += int((cfg.get("train") or {}).get("steps", 0))
        base = cfg.get("base_method")
        if not base:
            return total
        if base in seen:
            raise BenchError(f"base_method cycle through {base!r}", file, "steps_of")
        seen.add(str(base))
        cfg, _ = resolve_method(str(base), profile, steps, None, overrides, _resolving=chain)


def check_config(cfg: dict[str, Any], file: Path | str) -> RunConfig:
    """The typed :class:`~modp_bench.config.RunConfig` of a resolved method config, every section checked
    (the model built once on tiny dims) before anything is written or trained."""
    from .config import load_run_config
    from .policies import check_model, get_policy_spec

    run = load_run_config(cfg, file, get_policy_spec(str(cfg.get("policy")), file))
    spec = run.spec
    if spec.trains:
        check_model(run.policy, run.model, file)
    if run.base_method and spec.trains and spec.from_base is None:
        # Both files resolved without --set: the base run gets the same overrides, so they cannot split them.
        base, _ = resolve_method(run.base_method, run.profile)
        own, _ = resolve_method(run.method, run.profile)
        if base.get("policy") != run.policy or base.get("model") != own.get("model"):
            raise BenchError(
                f"a {run.policy} method continues its base run's weights: base_method {run.base_method!r} must "
                "have the same policy and model",
                file,
                "base_method",
            )
    return run
