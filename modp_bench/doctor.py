"""``modp-bench doctor``: check the installation, one row per check with pass/fail and the fix.

Checks that can crash the interpreter (a bad Vulkan driver aborts inside SAPIEN) run in a subprocess.
"""

from __future__ import annotations

import os
import subprocess
import sys
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

from rich.console import Console
from rich.table import Table

from .errors import BenchError
from .runtime import REPO_ROOT, asset_dir, configure

MANISKILL_VERSION = "3.0.1"
SETUP = "bash scripts/setup.sh"

VULKAN_PROBE = """
import sapien, sapien.render
summary = sapien.render.get_device_summary()
print(summary.strip().splitlines()[0] if summary.strip() else "no device listed")
sapien.Scene()  # creating the render system is what fails on a driver without the needed features
print("render system ok")
"""


@dataclass
class Check:
    name: str
    ok: bool
    detail: str
    fix: str = ""


def _version(pkg: str) -> str | None:
    try:
        return metadata.version(pkg)
    except metadata.PackageNotFoundError:
        return None


def check_python() -> Check:
    v = sys.version_info
    ok = v >= (3, 11)
    return Check("python", ok, f"{sys.version.split()[0]} ({sys.executable})", "" if ok else "use Python >= 3.11")


def check_torch() -> Check:
    try:
        import torch
    except Exception as exc:  # noqa: BLE001 - any import failure is the finding
        return Check("torch", False, f"import failed: {exc}", f"{SETUP} (installs torch==2.13.0, a CPU build)")
    dev = f"CUDA {torch.cuda.get_device_name(0)}" if torch.cuda.is_available() else "CPU only"
    return Check("torch", True, f"{torch.__version__}, {dev}, {torch.get_num_threads()} threads")


#: Environment variables that restrict the Vulkan loader to the driver manifests they list (the second is the
#: newer loader's name for the first).
VK_DRIVER_VARS = ("VK_ICD_FILENAMES", "VK_DRIVER_FILES")


def _vulkan_fix(env: dict[str, str]) -> str:
    """The fix for a failing Vulkan probe: a set ``VK_ICD_FILENAMES`` (it, not a missing Mesa, is the usual cause
    then) is named with the manifests it lists that do not exist; otherwise how to install Mesa's drivers."""
    for var in VK_DRIVER_VARS:
        value = env.get(var)
        if value:
            listed = [p for p in value.split(os.pathsep) if p]
            missing = [p for p in listed if not Path(p).is_file()]
            why = f"{len(missing)} of its {len(listed)} file(s) do not exist: {', '.join(missing)}; " if missing else ""
            return (
                f"{var} is set ({value}) and limits Vulkan to those driver manifests; {why}point it at an "
                f"existing ICD JSON (e.g. /usr/share/vulkan/icd.d/lvp_icd.x86_64.json) or unset it"
            )
    return (
        "Debian 12: add bookworm-backports and `apt-get install -t bookworm-backports mesa-vulkan-drivers` "
        "(Mesa >= 25; 22.x lavapipe lacks features); Debian 13: `apt-get install mesa-vulkan-drivers`; "
        f"or run {SETUP} as root"
    )


def check_vulkan(timeout: float = 120.0, env: dict[str, str] | None = None) -> Check:
    env = dict(os.environ if env is None else env)
    fix = _vulkan_fix(env)
    try:
        res = subprocess.run(
            [sys.executable, "-c", VULKAN_PROBE], capture_output=True, text=True, timeout=timeout, env=env
        )
    except subprocess.TimeoutExpired:
        return Check("Vulkan device", False, f"probe timed out after {timeout:.0f} s", fix)
    lines = [ln for ln in res.stdout.splitlines() if ln.strip()]
    if res.returncode == 0 and "render system ok" in lines:
        return Check("Vulkan device", True, lines[0])
    err = (res.stderr.strip().splitlines() or [f"exit status {res.returncode}"])[-1]
    return Check("Vulkan device", False, f"{(lines or ['?'])[0]}; {err[:200]}", fix)


def check_maniskill() -> Check:
    v = _version("mani-skill")
    if v is None:
        return Check("ManiSkill", False, "mani-skill is not installed", f"pip install mani-skill=={MANISKILL_VERSION}")
    ok = v == MANISKILL_VERSION
    fix = "" if ok else f"pip install mani-skill=={MANISKILL_VERSION} (the grid is tested with it)"
    return Check("ManiSkill", ok, f"{v}, sapien {_version('sapien')}", fix)


def check_agent_assets(grid_path: str | Path | None) -> list[Check]:
    """For each grid agent: does its robot description file exist where ManiSkill will look?"""
    from .grid.config import load_grid

    grid = load_grid(grid_path)
    root = asset_dir()
    try:
        from mani_skill.agents.registration import REGISTERED_AGENTS

        from .grid.agents import register_grid_agents

        register_grid_agents(grid)
    except BenchError as exc:
        return [Check("agent assets", False, str(exc), f"fix the agent in {grid.source}")]
    except Exception as exc:  # noqa: BLE001
        return [Check("agent assets", False, f"cannot import ManiSkill agents: {exc}", SETUP)]
    out = []
    for a in grid.agents.values():
        name = f"assets {a.id} ({a.robot_uid})"
        spec = REGISTERED_AGENTS.get(a.robot_uid)
        if spec is None:
            out.append(
                Check(name, False, "robot uid is not registered", f"fix agents.{a.id}.robot_uid in {grid.source}")
            )
            continue
        cls = spec.agent_cls
        path = Path(str(cls.urdf_path or cls.mjcf_path))
        if path.is_file():
            out.append(Check(name, True, str(path)))
            continue
        ids = sorted(
            set(spec.asset_download_ids)
            | set(REGISTERED_AGENTS[a.base_uid].asset_download_ids if a.base_uid in REGISTERED_AGENTS else [])
        )
        shared = REPO_ROOT.parent / "shared" / "maniskill_assets"
        fix = (
            f"export MS_ASSET_DIR to a folder holding data/robots/... (e.g. {shared}), "
            f"or download: python -m mani_skill.utils.download_asset {' '.join(ids) or a.robot_uid}"
        )
        out.append(Check(name, False, f"missing {path} (MS_ASSET_DIR={root})", fix))
    return out


def check_sim_backend_here(grid_path: str | Path | None) -> Check:
    """The grid's ``sim_backend`` can run on this host (``physx_cuda`` needs a CUDA GPU)."""
    from .grid.config import check_sim_backend, load_grid

    grid = load_grid(grid_path)
    try:
        check_sim_backend(grid)
    except BenchError as exc:
        return Check("sim backend", False, exc.message, f"set sim_backend: physx_cpu in {grid.source}")
    return Check("sim backend", True, grid.sim_backend)


def check_metaworld() -> Check:
    try:
        import metaworld  # noqa: F401
    except Exception as exc:  # noqa: BLE001
        return Check("metaworld", False, f"import failed: {exc}", "pip install metaworld==3.1.1 mujoco")
    return Check("metaworld", True, f"{_version('metaworld')}, mujoco {_version('mujoco')}")


def run_checks(grid_path: str | Path | None = None) -> list[Check]:
    configure()
    checks = [check_python(), check_torch(), check_vulkan(), check_maniskill(), check_sim_backend_here(grid_path)]
    checks += check_agent_assets(grid_path)
    checks.append(check_metaworld())
    return checks


def run_doctor(grid_path: str | Path | None = None) -> int:
    """Print the checks as a table; exit status 1 when any fails."""
    checks = run_checks(grid_path)
    t = Table(title="modp-bench doctor")
    for col in ("check", "status", "detail", "fix"):
        t.add_column(col, overflow="fold")
    for c in checks:
        t.add_row(c.name, "[green]pass[/]" if c.ok else "[red]FAIL[/]", c.detail, c.fix)
    console = Console()
    console.print(t)
    n_fail = sum(not c.ok for c in checks)
    console.print(f"[{'red' if n_fail else 'green'}]{len(checks) - n_fail}/{len(checks)} checks passed[/]")
    return 1 if n_fail else 0
