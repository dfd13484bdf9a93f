"""The package's import graph has no cycles, including imports inside functions (which hide a cycle from the
interpreter but not from a reader)."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1] / "modp_bench"


def _modules() -> dict[str, Path]:
    out = {}
    for p in ROOT.rglob("*.py"):
        parts = list(p.relative_to(ROOT.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = p
    return out


def _imports(mod: str, path: Path, mods: dict[str, Path]) -> set[str]:
    package = mod.split(".") if path.name == "__init__.py" else mod.split(".")[:-1]
    deps: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            base = package[: len(package) - node.level + 1] if node.level else []
            target = ".".join(base + ([node.module] if node.module else [])) if node.level else (node.module or "")
            deps.update(t for t in [target, *(f"{target}.{a.name}" for a in node.names)] if t in mods)
        elif isinstance(node, ast.Import):
            deps.update(a.name for a in node.names if a.name in mods)
    # a module may use its own package's __init__ (re-exports); that is not a cycle of concerns
    return {d for d in deps if d != mod and not mod.startswith(d + ".")}


def test_no_import_cycles() -> None:
    mods = _modules()
    graph = {m: _imports(m, p, mods) for m, p in mods.items()}
    assert graph["modp_bench.run"], "the parser found no imports: the test would pass vacuously"
    state: dict[str, int] = {}  # 1 on the path, 2 done

    def visit(m: str, path: list[str]) -> None:
        state[m] = 1
        for d in sorted(graph[m]):
            if state.get(d) == 1:
                cycle = path[path.index(d) :] + [d]
                raise AssertionError("import cycle: " + " -> ".join(cycle))
            if d not in state:
                visit(d, [*path, d])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [m])


def test_an_installed_wheel_finds_the_method_files(tmp_path: Path) -> None:
    """baselines/ is editable at the repository's top level and packaged as modp_bench/baselines in a wheel."""
    import shutil
    import subprocess
    import sys
    import zipfile

    repo = ROOT.parent
    assert (ROOT / "baselines").resolve() == (repo / "baselines").resolve()
    src = tmp_path / "src"  # a copy, so that the build leaves nothing in the checkout
    skip = shutil.ignore_patterns("__pycache__", "*.egg-info")
    shutil.copytree(ROOT, src / "modp_bench", symlinks=True, ignore=skip)
    shutil.copytree(repo / "baselines", src / "baselines", ignore=skip)
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(repo / name, src / name)
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            str(src),
            "--no-deps",
            "--no-build-isolation",
            "-q",
            "-w",
            str(tmp_path),
        ],
        check=True,
        capture_output=True,
    )
    (wheel,) = tmp_path.glob("modp_bench-*.whl")
    site = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(site)
    shipped = {p.name for p in (site / "modp_bench" / "baselines").glob("*.yaml")}
    assert shipped == {p.name for p in (repo / "baselines").glob("*.yaml")} and "hpt.yaml" in shipped
    code = "import modp_bench.methods as m; print(m.resolve_method('modp', 'quick')[1])"
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, env={"PYTHONPATH": str(site)}, capture_output=True, text=True
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert Path(out.stdout.strip()) == site / "modp_bench" / "baselines" / "modp.yaml"
