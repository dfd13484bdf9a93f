"""One typed config per run: :class:`RunConfig`, built once from a resolved method file by one loader.

:func:`load_section` is the only place a YAML mapping becomes a dataclass (docs/training.md, "Method files"). Its
rules, for every section of every suite and policy (``train``, ``model``, ``eval``, ``data``, a policy's own
sections such as ``modp``):

- an unknown key is an error naming the file and ``section.key``;
- a value must have its field's type: an int is a float, a bool is not an int, a string is never read as a
  number or a bool (``--set`` values are typed before, by :mod:`modp_bench.methods`);
- a float must be finite; a field's bounds (:func:`bounded`) are checked, then the section's ``check`` method
  (rules between fields).

The method file's YAML layer (``extends``, ``profiles``, ``--set``) is :mod:`modp_bench.methods`; the suite adds
the run's record (protocol, split, tasks, ...) in :meth:`RunConfig.with_run`.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

from .errors import BenchError

T = TypeVar("T")

#: Largest training seed: numpy's generators take seeds below 2**32.
MAX_SEED = 2**32 - 1


def bounded(
    default: Any,
    *,
    ge: float | None = None,
    gt: float | None = None,
    le: float | None = None,
    lt: float | None = None,
    choices: tuple[Any, ...] | None = None,
) -> Any:
    """A dataclass field with its bounds, said once (``ge``/``gt``/``le``/``lt``, or ``choices``)."""
    meta = {k: v for k, v in (("ge", ge), ("gt", gt), ("le", le), ("lt", lt), ("choices", choices)) if v is not None}
    return field(default=default, metadata=meta)


def _type_name(hint: Any) -> str:
    return getattr(hint, "__name__", None) or str(hint).replace("typing.", "")


def _typed(value: Any, hint: Any, file: Path | str | None, where: str) -> Any:
    """``value`` checked against the type ``hint`` (no coercion but int -> float)."""
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(hint)
        if value is None and type(None) in args:
            return None
        rest = [a for a in args if a is not type(None)]
        if len(rest) == 1:
            return _typed(value, rest[0], file, where)
        for a in rest:
            try:
                return _typed(value, a, file, where)
            except BenchError:
                continue
        raise BenchError(f"expected {' or '.join(_type_name(a) for a in rest)}, got {value!r}", file, where)
    if hint is Any:
        return value
    if dataclasses.is_dataclass(hint):
        return load_section(hint, value, file, where)
    if hint is bool:
        ok = isinstance(value, bool)
    elif hint is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif hint is float:
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        if ok:
            value = float(value)
            if not math.isfinite(value):
                raise BenchError(f"must be a finite number, got {value!r}", file, where)
    elif hint is str:
        ok = isinstance(value, str)
    elif (origin or hint) in (list, dict):
        ok = isinstance(value, origin or hint)
    else:
        ok = isinstance(value, hint)
    if not ok:
        raise BenchError(f"expected {_type_name(origin or hint)}, got {value!r}", file, where)
    return value


def check_bounds(obj: Any, file: Path | str | None, section: str) -> None:
    """Every :func:`bounded` field of the dataclass ``obj`` within its bounds."""
    for f in dataclasses.fields(obj):
        meta, v = f.metadata, getattr(obj, f.name)
        if not meta or v is None:
            continue
        where = f"{section}.{f.name}" if section else f.name
        if "choices" in meta and v not in meta["choices"]:
            raise BenchError(f"expected one of {', '.join(map(str, meta['choices']))}, got {v!r}", file, where)
        for key, ok, text in (
            ("ge", lambda x, b: x >= b, ">="),
            ("gt", lambda x, b: x > b, ">"),
            ("le", lambda x, b: x <= b, "<="),
            ("lt", lambda x, b: x < b, "<"),
        ):
            if key in meta and not ok(v, meta[key]):
                raise BenchError(f"must be {text} {meta[key]}, got {v!r}", file, where)


def load_section(cls: type[T], raw: Any, file: Path | str | None, section: str) -> T:
    """``cls`` built from the mapping ``raw`` by the module's rules; errors name ``file`` and ``section.key``."""
    if raw is None:
        raw = {}
    if isinstance(raw, cls):
        raw = dataclasses.asdict(raw)
    if not isinstance(raw, dict):
        raise BenchError(f"expected a mapping, got {type(raw).__name__}", file, section)
    hints = typing.get_type_hints(cls)
    known = [f.name for f in dataclasses.fields(cls) if f.init]
    values = {}
    for key, value in raw.items():
        where = f"{section}.{key}" if section else str(key)
        if key not in known:
            raise BenchError(f"unknown key (known: {', '.join(known)})", file, where)
        values[key] = _typed(value, hints[key], file, where)
    try:
        out = cls(**values)
    except TypeError as exc:  # a required field left out
        raise BenchError(str(exc).split(".__init__() ")[-1], file, section or None) from None
    check_bounds(out, file, section)
    check = getattr(out, "check", None)
    if check is not None:
        check(file)
    return out


def as_dict(obj: Any) -> dict[str, Any]:
    """A section as the plain mapping config.yaml records."""
    return dataclasses.asdict(obj)


# -- the sections every run shares ----------------------------------------------------------------------------
@dataclass
class EvalConfig:
    """``eval:``: how the held-out cells are evaluated (docs/training.md, "Evaluation")."""

    episodes: int = bounded(30, ge=1)
    seeds: str = bounded("evaluation", choices=("evaluation", "selection"))  # modp_bench/seeds.py
    stop_at_success: bool = False
    parallel_envs: int = bounded(1, ge=1)  # envs of a cell stepped in lockstep (policies; the experts run one)
    cells: str = "all"  # or a subset of the split's test cells, e.g. a4:e5
    chunk_execution: str = bounded("first", choices=("first", "ensemble"))  # evaluate.CHUNK_EXECUTION
    ensemble_decay: float = 0.01  # ACT's weight decay of the temporal ensemble (< 0: the newest weighs most)


@dataclass
class DataConfig:
    """``data:``: how the demonstrations are used."""

    val_episodes: int = bounded(2, ge=0)  # held out per training cell for the validation loss


@dataclass
class TrainConfig:
    """The ``train:`` section of a method YAML (``baselines/*.yaml``)."""

    steps: int = bounded(1000, ge=1)
    batch_size: int = bounded(80, ge=1)
    #: Samples per training cell per step; 0 = ``batch_size`` split evenly over the cells.
    batch_per_cell: int = bounded(0, ge=0)
    lr: float = bounded(1e-3, gt=0.0)
    lr_floor: float = bounded(1e-5, ge=0.0)
    warmup_steps: int = bounded(100, ge=0)
    weight_decay: float = bounded(1e-4, ge=0.0)
    grad_clip: float = bounded(1.0, gt=0.0)  # max gradient norm
    log_every: int = bounded(10, ge=1)
    val_every: int = bounded(100, ge=1)
    ckpt_every: int = bounded(250, ge=1)
    seed: int = bounded(0, ge=0, le=MAX_SEED)

    @classmethod
    def from_dict(cls, d: dict[str, Any], file: str | None = None) -> TrainConfig:
        """The typed section (:func:`modp_bench.config.load_section`); errors name ``train.<key>``."""
        return load_section(cls, d, file, "train")

    def check(self, file: Path | str | None = None) -> None:
        if self.lr_floor > self.lr:
            raise BenchError(f"must be <= train.lr ({self.lr}), got {self.lr_floor}", file, "train.lr_floor")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass
class RunConfig:
    """The resolved config of one run: the method file's keys, typed, and the run's record.

    ``model`` is the policy's registered model dataclass (:mod:`modp_bench.policies`); ``sections`` holds the
    sections a policy declares beside it (MoDP's ``modp``). ``record`` is what the suite adds (grid: protocol,
    group, grid, split, eval_cells; MetaWorld: mode, tasks, agent, demos_per_task); ``to_dict`` is config.yaml.
    """

    method: str
    policy: str
    profile: str = "quick"
    plugin: str | None = None
    interface: str | None = None
    base_method: str | None = None
    train_on_test: bool = False
    model_size: str | None = None
    train: TrainConfig | None = None  # for a policy that trains
    data: DataConfig = field(default_factory=DataConfig)
    eval: Any = field(default_factory=EvalConfig)  # EvalConfig, or the suite's own evaluation section
    model: Any = None
    sections: dict[str, Any] = field(default_factory=dict)
    # the run (set by the suite)
    suite: str = "grid"
    seed: int = bounded(0, ge=0, le=MAX_SEED)
    init: str | None = None
    freeze_trunk: bool = False
    demos: str | None = None
    device: str = "cpu"
    record: dict[str, Any] = field(default_factory=dict)
    #: the registered policy (:class:`modp_bench.policies.PolicySpec`), set by :func:`load_run_config`
    spec: Any = field(default=None, init=False, repr=False, compare=False)

    def section(self, name: str) -> Any:
        return self.sections[name]

    def replace(self, **changes: Any) -> RunConfig:
        """A copy with ``changes`` (``dataclasses.replace`` that keeps :attr:`spec`)."""
        out = dataclasses.replace(self, **changes)
        out.spec = self.spec
        return out

    def with_run(self, **record: Any) -> RunConfig:
        """This config with the run's fields set (``seed``, ``init``, ...: typed fields; the rest: ``record``)."""
        own = {f.name for f in dataclasses.fields(self) if f.init} - {"record", "sections"}
        fixed = {k: v for k, v in record.items() if k in own}
        rest = {k: v for k, v in record.items() if k not in own}
        out = self.replace(**fixed, record={**self.record, **rest})
        check_bounds(out, None, "")
        if out.train is not None and "seed" in fixed:
            out.train = dataclasses.replace(out.train, seed=int(out.seed))
        return out

    def to_dict(self) -> dict[str, Any]:
        """config.yaml: the method's keys (sections as mappings), then the run's."""
        out: dict[str, Any] = {"method": self.method, "policy": self.policy}
        if self.plugin is not None:
            out["plugin"] = self.plugin
        out["train_on_test"] = self.train_on_test
        for key in ("interface", "model_size"):
            if getattr(self, key) is not None:
                out[key] = getattr(self, key)
        if self.train is not None:
            out["train"] = as_dict(self.train)
        out["data"] = as_dict(self.data)
        out["eval"] = as_dict(self.eval)
        if self.base_method is not None:
            out["base_method"] = self.base_method
        out.update({k: as_dict(v) for k, v in self.sections.items()})
        out["profile"] = self.profile
        if self.model is not None:
            out["model"] = as_dict(self.model)
        out["suite"] = self.suite
        out.update({k: v for k, v in self.record.items() if k in ("protocol", "group", "mode")})
        out.update(seed=self.seed, init=self.init, freeze_trunk=self.freeze_trunk)
        out.update({k: v for k, v in self.record.items() if k not in out})
        out.update(demos=self.demos, device=self.device)
        return out


#: RunConfig keys a method file may hold (the rest are the run's, set by the suite).
METHOD_KEYS = (
    "method",
    "policy",
    "profile",
    "plugin",
    "interface",
    "base_method",
    "train_on_test",
    "model_size",
    "train",
    "data",
    "eval",
    "model",
)


def load_run_config(raw: dict[str, Any], file: Path | str, spec: Any) -> RunConfig:
    """The typed :class:`RunConfig` of a resolved method config (:func:`modp_bench.methods.resolve_method`) whose
    policy is registered as ``spec`` (:class:`modp_bench.policies.PolicySpec`): every section through
    :func:`load_section`, ``model`` and the policy's own sections by the classes the registration names; unknown
    top-level keys are errors."""
    if not isinstance(raw, dict):
        raise BenchError("a method file must be a mapping", file)
    model_spec = spec.model_spec()
    known = (*METHOD_KEYS, *spec.sections)
    for key in raw:
        if key not in known:
            raise BenchError(f"unknown key (known: {', '.join(known)})", file, str(key))
    head = {k: raw[k] for k in METHOD_KEYS if k in raw and k not in ("train", "model", "data", "eval")}
    cfg = load_section(RunConfig, head, file, "")
    cfg.spec = spec
    if spec.trains:
        cfg.train = load_section(TrainConfig, raw.get("train"), file, "train")
        cfg.model = load_section(model_spec.config_cls, raw.get("model"), file, "model")
    elif raw.get("train") is not None or raw.get("model") is not None:
        key = "train" if raw.get("train") is not None else "model"
        raise BenchError(f"policy {spec.name!r} trains nothing", file, key)
    cfg.data = load_section(DataConfig, raw.get("data"), file, "data")
    cfg.eval = load_section(EvalConfig, raw.get("eval"), file, "eval")
    cfg.sections = {name: load_section(cls, raw.get(name), file, name) for name, cls in spec.sections.items()}
    if spec.base_policy is not None and not cfg.base_method:
        raise BenchError(
            f"policy {spec.name} builds on a finished {spec.base_policy} run: name it with base_method:",
            file,
            "base_method",
        )
    return cfg
