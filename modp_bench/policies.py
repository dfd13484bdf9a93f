"""The policy registry: every policy a method file can name (``policy: hpt``), registered beside its class.

A policy's module registers it once (docs/plugins.md)::

    @register_policy("mlp", MLPConfig)
    def build_mlp(cfg: MLPConfig, dims, sharing) -> nn.Module: ...

``build(cfg, dims, sharing)`` gets the typed ``model:`` section, ``(agent_dims, env_dims, action_dims)`` and the
interface's sharing (:mod:`modp_bench.interface`). The built-in policies register in their own modules:
``hpt`` (:mod:`modp_bench.models.hpt`), ``mlp`` (:mod:`modp_bench.models.mlp`), ``modp``
(:mod:`modp_bench.models.modp`: built on a finished ``hpt`` run, with its own ``modp:`` section) and ``expert``
(:mod:`modp_bench.experts`: nothing trained, grid only). A run's checkpoint keeps the policy name, model section,
dims and sharing, which :func:`build_policy_model` needs to rebuild it (``pipeline.load_policy_run``).

What the pipeline calls on a built policy is :class:`Policy`.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

from torch import nn

from .errors import BenchError

#: The modules that register the built-in policies (imported on the first lookup).
BUILTIN_MODULES = ("modp_bench.models.hpt", "modp_bench.models.mlp", "modp_bench.models.modp", "modp_bench.experts")


@runtime_checkable
class Policy(Protocol):
    """What the pipeline needs of a trainable policy (an ``nn.Module``).

    Required: ``forward(agent_obs, env_obs, agent, env)`` -> an action chunk ``[B, horizon, action_dim]`` of
    normalised actions; ``compute_loss(batches)`` -> ``(loss, logs)`` over one batch per training cell.

    Optional hooks, called when present: ``prepare(dataset) -> dict`` (fresh runs only, before the optimiser is
    built), ``after_step(step)`` (after every optimiser step), ``diagnostics(batches) -> dict`` (over the
    evaluation inputs; recorded in metrics.json), ``trunk`` (an ``nn.Module`` that ``--init`` loads and
    ``--freeze-trunk`` fixes).
    """

    def forward(self, agent_obs: Any, env_obs: Any, agent: str, env: str) -> Any: ...

    def compute_loss(self, batches: list[dict[str, Any]]) -> tuple[Any, dict[str, float]]: ...


def hook(policy: Any, name: str) -> Callable[..., Any] | None:
    """The optional hook ``name`` of :class:`Policy` on ``policy``, or None."""
    return getattr(policy, name, None)


def trunk_of(policy: Any) -> nn.Module | None:
    """The policy's trunk (the :class:`Policy` attribute ``trunk``), or None."""
    trunk = getattr(policy, "trunk", None)
    return trunk if isinstance(trunk, nn.Module) else None


@dataclass(frozen=True)
class PolicySpec:
    """A registered policy.

    ``config_cls``: its ``model:`` section (None: the model section of ``base_policy``). ``build(cfg, dims,
    sharing)``: a fresh module. ``base_policy``: the policy of the finished run it builds on (``base_method:``),
    turned into this one by ``from_base(base_module, cfg, file)`` (``cfg``: the :class:`~modp_bench.config.
    RunConfig`). ``sections``: root config sections it owns, name -> dataclass. ``trains``: False for a policy
    that acts without training (the scripted experts), which gives ``make_actor(grid)`` instead.
    ``suites``: where it runs.
    """

    name: str
    config_cls: type | None
    build: Callable[[Any, tuple[dict, dict, dict], dict | None], nn.Module] | None = None
    base_policy: str | None = None
    from_base: Callable[[nn.Module, Any, Path | str], nn.Module] | None = None
    sections: dict[str, type] = field(default_factory=dict)
    trains: bool = True
    make_actor: Callable[[Any], Callable[[str, str], Any]] | None = None
    suites: tuple[str, ...] = ("grid", "metaworld")

    def model_spec(self) -> PolicySpec:
        """The spec whose ``config_cls`` types this policy's ``model:`` section."""
        return get_policy_spec(self.base_policy) if self.config_cls is None and self.base_policy else self

    def config(self, model: Any, file: Path | str | None = None) -> Any:
        """The typed ``model:`` section (:func:`modp_bench.config.load_section`)."""
        from .config import load_section

        spec = self.model_spec()
        if spec.config_cls is None:
            raise BenchError(f"policy {self.name!r} has no model section", file, "model")
        return load_section(spec.config_cls, model, file, "model")


POLICIES: dict[str, PolicySpec] = {}
#: The module that registered each policy: the same module registering again (a plugin file imported anew)
#: replaces its entry; another module clashes.
_MODULES: dict[str, str] = {}


def _register(spec: PolicySpec, module: str) -> None:
    if spec.name in POLICIES and _MODULES[spec.name] != module:
        raise ValueError(f"policy {spec.name!r} is registered twice")
    POLICIES[spec.name] = spec
    _MODULES[spec.name] = module


def register_policy(name: str, config_cls: type | None, **options: Any) -> Callable[[Callable], Callable]:
    """Decorator: register ``build(cfg, dims, sharing) -> nn.Module`` as policy ``name``; ``options`` are the
    other :class:`PolicySpec` fields."""

    def deco(fn: Callable) -> Callable:
        _register(PolicySpec(name, config_cls, fn, **options), fn.__module__)
        return fn

    return deco


def register_spec(spec: PolicySpec, module: str) -> None:
    """Register a policy that is not built by a ``build`` function (MoDP from its base run, the experts)."""
    _register(spec, module)


_BUILTIN_DONE = False


def _register_builtin() -> None:
    global _BUILTIN_DONE
    if _BUILTIN_DONE:
        return
    _BUILTIN_DONE = True
    for module in BUILTIN_MODULES:
        importlib.import_module(module)


def registered_policies() -> list[str]:
    """Names of the registered policies: the built-in ones and any a loaded plugin registered."""
    _register_builtin()
    return sorted(POLICIES)


def get_policy_spec(name: str, file: Path | str | None = None) -> PolicySpec:
    _register_builtin()
    if name not in POLICIES:
        raise BenchError(f"unknown policy {name!r} (known: {', '.join(sorted(POLICIES))})", file, "policy")
    return POLICIES[name]


def build_policy_model(name: str, model: Any, dims: tuple, sharing: dict | None, file=None) -> nn.Module:
    """A fresh module of policy ``name`` (one with a ``build``) from its ``model:`` section."""
    spec = get_policy_spec(name, file)
    if spec.build is None:
        raise BenchError(f"policy {name!r} is not built from a model section", file, "policy")
    cfg = spec.config(model, file)
    try:
        return spec.build(cfg, tuple(dims), sharing)
    except (ValueError, AssertionError) as exc:
        raise BenchError(f"cannot build {name} ({exc})", file, "model") from None


def check_model(name: str, model: Any, file=None) -> None:
    """Build policy ``name``'s model (that of its ``base_policy`` where it has none) on one tiny agent / env
    before any run folder is written: sizes the model cannot be built with are a BenchError naming ``model``."""
    spec = get_policy_spec(name, file).model_spec()
    build_policy_model(spec.name, model, ({"a": 3}, {"e": 3}, {"a": 2}), None, file)
