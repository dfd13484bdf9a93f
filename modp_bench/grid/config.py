"""Typed loader for the grid YAML (``modp_bench/configs/grid.yaml``).

The grid is data: agents, environments and their domains live in the YAML, and no code hard-codes cells.
Every validation failure raises :class:`~modp_bench.errors.BenchError` naming the file and the field.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import yaml

from ..errors import BenchError
from ..runtime import PACKAGE_ROOT

DEFAULT_GRID = PACKAGE_ROOT / "configs" / "grid.yaml"


@dataclass(frozen=True)
class AgentSpec:
    id: str
    robot_uid: str
    family: str
    domain: str
    description: str = ""
    base_uid: str | None = None
    joint_limits: dict[str, tuple[float, float]] = field(default_factory=dict)


@dataclass(frozen=True)
class EnvSpec:
    id: str
    env_id: str
    domain: str
    max_episode_steps: int
    description: str = ""
    kwargs: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Grid:
    name: str
    control_mode: str
    sim_backend: str
    agents: dict[str, AgentSpec]
    envs: dict[str, EnvSpec]
    source: str = ""

    @property
    def cells(self) -> list[tuple[str, str]]:
        return [(a, e) for a in self.agents for e in self.envs]

    def agent_domains(self) -> dict[str, list[str]]:
        return _blocks({a.id: a.domain for a in self.agents.values()})

    def env_domains(self) -> dict[str, list[str]]:
        return _blocks({e.id: e.domain for e in self.envs.values()})

    def hash(self) -> str:
        """A short content hash: runs and splits made from different grids are never mixed."""
        payload = {
            "control_mode": self.control_mode,
            "agents": {k: asdict(v) for k, v in sorted(self.agents.items())},
            "envs": {k: asdict(v) for k, v in sorted(self.envs.items())},
        }
        return hashlib.sha256(json.dumps(payload, sort_keys=True, default=list).encode()).hexdigest()[:12]

    def check_agent(self, agent: str, where: str = "agent") -> AgentSpec:
        if agent not in self.agents:
            raise BenchError(f"unknown agent {agent!r} (known: {', '.join(self.agents)})", self.source, where)
        return self.agents[agent]

    def check_env(self, env: str, where: str = "env") -> EnvSpec:
        if env not in self.envs:
            raise BenchError(f"unknown env {env!r} (known: {', '.join(self.envs)})", self.source, where)
        return self.envs[env]

    def parse_cells(self, text: str, where: str = "--cells") -> list[tuple[str, str]]:
        """Parse ``all`` or ``a1:e4,a2:e5`` (``a1:*`` and ``*:e4`` allowed) into cells of this grid."""
        if text.strip() in ("all", "*"):
            return self.cells
        out: list[tuple[str, str]] = []
        for item in [t.strip() for t in text.split(",") if t.strip()]:
            if ":" not in item:
                raise BenchError(f"cell {item!r} is not AGENT:ENV (e.g. a1:e4)", None, where)
            a, e = item.split(":", 1)
            agents = list(self.agents) if a == "*" else [self.check_agent(a, where).id]
            envs = list(self.envs) if e == "*" else [self.check_env(e, where).id]
            out += [(x, y) for x in agents for y in envs if (x, y) not in out]
        if not out:
            raise BenchError("no cells given", None, where)
        return out


def cell_key(agent: str, env: str) -> str:
    """The string form of a cell used in file names and JSON keys: ``a1:e4``."""
    return f"{agent}:{env}"


def _blocks(mapping: dict[str, str]) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for item, dom in mapping.items():
        out.setdefault(dom, []).append(item)
    return out


def _req(d: dict, key: str, typ: type | tuple[type, ...], file: str, where: str) -> Any:
    if not isinstance(d, dict) or key not in d:
        raise BenchError("missing required field", file, f"{where}.{key}")
    v = d[key]
    if not isinstance(v, typ):
        name = typ.__name__ if isinstance(typ, type) else "/".join(t.__name__ for t in typ)
        raise BenchError(f"expected {name}, got {type(v).__name__}", file, f"{where}.{key}")
    return v


#: Largest YAML input, in bytes (grid, split and method files are a few kB).
MAX_YAML_BYTES = 4 * 1024 * 1024
#: Most nodes a YAML document may expand to, aliases counted as copies ("billion laughs" guard).
MAX_YAML_NODES = 100_000


class _SafeBoundedLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that refuses a document whose aliases expand beyond :data:`MAX_YAML_NODES` nodes, or
    that refers to itself: PyYAML shares an aliased node, but every consumer that walks the result (merging,
    validation, ``json.dumps``, writing config.yaml) pays for each copy."""

    def compose_document(self) -> Any:
        node = super().compose_document()
        _check_expansion(node)
        return node


class _YamlTooBig(Exception):
    pass


def _check_expansion(root: Any) -> None:
    """Count ``root``'s nodes with aliases expanded, memoised per node: linear in the document's size."""
    sizes: dict[int, int] = {}
    open_nodes: set[int] = set()

    def size(node: Any) -> int:
        key = id(node)
        if key in sizes:
            return sizes[key]
        if key in open_nodes:
            raise _YamlTooBig("an alias refers to the node that holds it (a recursive structure)")
        open_nodes.add(key)
        total = 1
        if isinstance(node, yaml.SequenceNode):
            total += sum(size(child) for child in node.value)
        elif isinstance(node, yaml.MappingNode):
            total += sum(size(k) + size(v) for k, v in node.value)
        open_nodes.discard(key)
        if total > MAX_YAML_NODES:
            raise _YamlTooBig(f"aliases expand it to more than {MAX_YAML_NODES} values (a YAML alias bomb?)")
        sizes[key] = total
        return total

    if root is not None:
        size(root)


def parse_yaml(text: str, file: str | Path | None = None, field: str | None = None) -> Any:
    """``yaml.safe_load`` of ``text`` with one-line errors naming ``file`` (and ``field``): malformed YAML,
    nesting deeper than Python's recursion allows, aliases that expand beyond :data:`MAX_YAML_NODES`."""
    try:
        return yaml.load(text, Loader=_SafeBoundedLoader)  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}" if mark is not None else None
        what = f"{field}: {where}" if field and where else field or where
        raise BenchError(f"malformed YAML ({getattr(exc, 'problem', None) or exc})", file, what) from None
    except _YamlTooBig as exc:
        raise BenchError(f"refused: {exc}", file, field) from None
    except RecursionError:
        raise BenchError(
            "refused: nested too deeply (brackets or indentation hundreds of levels deep)", file, field
        ) from None


def load_yaml(path: str | Path) -> Any:
    """Read a YAML file (:func:`parse_yaml`) with a one-line error naming the file on any failure: unreadable,
    larger than :data:`MAX_YAML_BYTES`, not UTF-8, malformed, too deep, an alias bomb."""
    path = Path(path)
    try:
        with path.open("rb") as fh:
            data = fh.read(MAX_YAML_BYTES + 1)
    except OSError as exc:
        raise BenchError(f"cannot read ({exc.strerror or type(exc).__name__})", path) from None
    if len(data) > MAX_YAML_BYTES:
        raise BenchError(f"refused: larger than {MAX_YAML_BYTES // (1024 * 1024)} MiB (not a config file?)", path)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise BenchError(f"not UTF-8 text (byte {exc.start}: {exc.reason})", path) from None
    return parse_yaml(text, path)


#: ManiSkill's simulation backend names (``mani_skill.envs.utils.system.backend``).
SIM_BACKENDS = ("physx_cpu", "cpu", "physx_cuda", "cuda", "gpu")
#: Those that simulate on the CPU; the others need a CUDA GPU.
CPU_SIM_BACKENDS = ("physx_cpu", "cpu")


def check_sim_backend(grid: Grid) -> None:
    """The grid's ``sim_backend`` can run here: a GPU backend (``physx_cuda``) on a host without CUDA is one
    BenchError naming the grid file's ``sim_backend``, before any env is built (ManiSkill would fail deep inside
    SAPIEN)."""
    if grid.sim_backend in CPU_SIM_BACKENDS:
        return
    import torch

    if not torch.cuda.is_available():
        raise BenchError(
            f"{grid.sim_backend!r} simulates on a CUDA GPU and this host has none (torch sees no CUDA device); "
            "use sim_backend: physx_cpu",
            grid.source,
            "sim_backend",
        )


_GRID_KEYS = ("name", "control_mode", "sim_backend", "agents", "envs")
_AGENT_KEYS = ("robot_uid", "family", "domain", "description", "base_uid", "joint_limits")
_ENV_KEYS = ("env_id", "domain", "max_episode_steps", "description", "kwargs")


def _known_keys(raw: dict, known: tuple[str, ...], file: str, prefix: str) -> None:
    unknown = sorted(str(k) for k in raw if k not in known)
    if unknown:
        raise BenchError(f"unknown key (known: {', '.join(known)})", file, f"{prefix}{unknown[0]}")


def load_grid(path: str | Path | None = None) -> Grid:
    """Load and validate a grid YAML. ``None`` loads the packaged default grid."""
    path = Path(path) if path is not None else DEFAULT_GRID
    file = str(path)
    raw = load_yaml(path)
    if not isinstance(raw, dict):
        raise BenchError("top level must be a mapping", file)
    _known_keys(raw, _GRID_KEYS, file, "")
    backend = str(raw.get("sim_backend", "physx_cpu"))
    if backend not in SIM_BACKENDS:
        raise BenchError(f"unknown sim backend {backend!r} (known: {', '.join(SIM_BACKENDS)})", file, "sim_backend")
    agents_raw = _req(raw, "agents", dict, file, "grid")
    envs_raw = _req(raw, "envs", dict, file, "grid")
    agents: dict[str, AgentSpec] = {}
    for aid, a in agents_raw.items():
        w = f"agents.{aid}"
        if isinstance(a, dict):
            _known_keys(a, _AGENT_KEYS, file, f"{w}.")
        limits = a.get("joint_limits") or {} if isinstance(a, dict) else {}
        if not isinstance(limits, dict):
            raise BenchError("expected a mapping joint -> [low, high]", file, f"{w}.joint_limits")
        parsed: dict[str, tuple[float, float]] = {}
        for joint, lim in limits.items():
            ok = isinstance(lim, (list, tuple)) and len(lim) == 2 and all(isinstance(x, (int, float)) for x in lim)
            if not ok or lim[0] >= lim[1]:
                raise BenchError("expected [low, high] with low < high", file, f"{w}.joint_limits.{joint}")
            parsed[joint] = (float(lim[0]), float(lim[1]))
        agents[str(aid)] = AgentSpec(
            id=str(aid),
            robot_uid=_req(a, "robot_uid", str, file, w),
            family=_req(a, "family", str, file, w),
            domain=_req(a, "domain", str, file, w),
            description=str(a.get("description", "")),
            base_uid=a.get("base_uid"),
            joint_limits=parsed,
        )
    envs: dict[str, EnvSpec] = {}
    for eid, e in envs_raw.items():
        w = f"envs.{eid}"
        if isinstance(e, dict):
            _known_keys(e, _ENV_KEYS, file, f"{w}.")
        steps = _req(e, "max_episode_steps", int, file, w)
        if steps <= 0:
            raise BenchError("must be positive", file, f"{w}.max_episode_steps")
        kwargs = e.get("kwargs") or {}
        if not isinstance(kwargs, dict):
            raise BenchError("expected a mapping", file, f"{w}.kwargs")
        envs[str(eid)] = EnvSpec(
            id=str(eid),
            env_id=_req(e, "env_id", str, file, w),
            domain=_req(e, "domain", str, file, w),
            max_episode_steps=steps,
            description=str(e.get("description", "")),
            kwargs=dict(kwargs),
        )
    if not agents or not envs:
        raise BenchError("a grid needs at least one agent and one env", file, "grid")
    return Grid(
        name=str(raw.get("name", path.stem)),
        control_mode=_req(raw, "control_mode", str, file, "grid"),
        sim_backend=backend,
        agents=agents,
        envs=envs,
        source=file,
    )
