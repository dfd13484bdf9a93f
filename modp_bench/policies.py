"""The policy registry: how a policy named in a method file is built from a dataset's dims and loaded back.

A method YAML names its policy (``policy: hpt``); the policy's Python file registers it once::

    @register_policy("mlp", MLPConfig)
    def build_mlp(cfg: MLPConfig, dims, sharing) -> nn.Module: ...

``build(cfg, dims, sharing)`` gets the typed ``model:`` section, ``(agent_dims, env_dims, action_dims)`` and the
interface's sharing (:mod:`modp_bench.interface`). A run's checkpoint keeps the policy name, model section,
dims and sharing, which :func:`build_policy_model` needs to rebuild it (``pipeline.load_policy_run``). ``modp``
(built on a finished base run) is built by :mod:`modp_bench.pipeline`; ``expert`` (nothing trained) runs on the
grid only (:mod:`modp_bench.run`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from torch import nn

from .errors import BenchError
from .sections import value_has_type


@dataclass(frozen=True)
class PolicySpec:
    name: str
    config_cls: type
    build: Callable[[Any, tuple[dict, dict, dict], dict | None], nn.Module]

    def config(self, model: dict[str, Any], file: Path | str | None = None) -> Any:
        """The typed ``model:`` section; unknown keys and wrong types are a BenchError naming the key."""
        known = {f.name: f for f in fields(self.config_cls)}
        unknown = sorted(set(model) - set(known))
        if unknown:
            raise BenchError(f"unknown model option(s) {unknown} (known: {', '.join(sorted(known))})", file, "model")
        defaults = self.config_cls()
        for k, v in model.items():
            want = type(getattr(defaults, k))
            if not value_has_type(v, want):
                raise BenchError(f"expected {want.__name__}, got {v!r}", file, f"model.{k}")
        return self.config_cls(
            **{k: (float(v) if type(getattr(defaults, k)) is float else v) for k, v in model.items()}
        )


POLICIES: dict[str, PolicySpec] = {}


def register_policy(name: str, config_cls: type):
    """Decorator: register ``build(cfg, dims, sharing) -> nn.Module`` as policy ``name``."""

    def deco(fn):
        # the same module registering again (a plugin file imported anew) replaces its entry; another clashes
        if name in POLICIES and POLICIES[name].build.__module__ != fn.__module__:
            raise ValueError(f"policy {name!r} is registered twice")
        POLICIES[name] = PolicySpec(name, config_cls, fn)
        return fn

    return deco


def registered_policies() -> list[str]:
    """Names of the registered policies: the built-in ones and any a loaded plugin registered."""
    _register_builtin()
    return sorted(POLICIES)


def get_policy_spec(name: str, file: Path | str | None = None) -> PolicySpec:
    _register_builtin()
    if name not in POLICIES:
        raise BenchError(f"unknown policy {name!r} (known: {', '.join(sorted(POLICIES))})", file, "policy")
    return POLICIES[name]


def build_policy_model(name: str, model: dict[str, Any], dims: tuple, sharing: dict | None, file=None) -> nn.Module:
    spec = get_policy_spec(name, file)
    cfg = spec.config(model, file)
    try:
        return spec.build(cfg, tuple(dims), sharing)
    except (ValueError, AssertionError) as exc:
        raise BenchError(f"cannot build {name} ({exc})", file, "model") from None


def check_model(name: str, model: dict[str, Any], file=None) -> None:
    """Build policy ``name`` from its ``model:`` section on one tiny agent / env (before any run folder is
    written): wrong types, unknown keys and sizes the model cannot be built with are a BenchError naming
    ``model``."""
    build_policy_model(name, model, ({"a": 3}, {"e": 3}, {"a": 2}), None, file)


_BUILTIN_DONE = False


def _register_builtin() -> None:
    global _BUILTIN_DONE
    if _BUILTIN_DONE:
        return
    _BUILTIN_DONE = True
    from .models.hpt import HPTPolicy, ModelConfig
    from .models.mlp import MLPConfig, MLPPolicy

    @register_policy("hpt", ModelConfig)
    def build_hpt(cfg: ModelConfig, dims: tuple, sharing: dict | None) -> nn.Module:
        if cfg.d_model % cfg.n_heads:
            raise ValueError(f"model.d_model {cfg.d_model} is not divisible by model.n_heads {cfg.n_heads}")
        return HPTPolicy(cfg, *dims, sharing=sharing)

    @register_policy("mlp", MLPConfig)
    def build_mlp(cfg: MLPConfig, dims: tuple, sharing: dict | None) -> nn.Module:
        return MLPPolicy(cfg, *dims, sharing=sharing)
