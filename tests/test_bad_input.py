"""Bad input never costs a retry: exit status 2, one line naming the file and the field, no traceback, and the
output folder exactly as before (nothing written: no new file and no new folder). Faults a rerun meets (a damaged
partial collection, a killed collect, a run that went NaN) are recovered or recorded instead.

Every CLI case goes through :func:`check_bad_input`, and :func:`test_the_checker_fails_when_it_must` breaks each
of its checks on purpose, so none of them can pass vacuously."""

from __future__ import annotations

import errno
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from helpers import TINY_TRAIN, Ep, collect_tiny, run_args, run_cli
from typer.testing import CliRunner

from modp_bench.cli import app
from modp_bench.errors import BenchError
from modp_bench.grid.config import DEFAULT_GRID
from modp_bench.runtime import REPO_ROOT


# -- the checker ------------------------------------------------------------------------------------------------
def snapshot(folder: Path) -> dict[str, Any]:
    """Every file (its bytes), folder and link under ``folder``: a new empty folder changes it too."""
    out: dict[str, Any] = {}
    for p in sorted(folder.rglob("*")):
        rel = str(p.relative_to(folder))
        if p.is_symlink():
            out[rel] = ("link", os.readlink(p))
        elif p.is_dir():
            out[rel] = ("folder",)
        else:
            out[rel] = p.read_bytes()
    return out


def _exists(path: Path) -> bool:
    """``lexists`` that does not hide errors: a path too long for the file system cannot exist."""
    try:
        os.lstat(path)
    except (FileNotFoundError, NotADirectoryError):
        return False
    except OSError as exc:
        if exc.errno == errno.ENAMETOOLONG:
            return False
        raise
    return True


def check_bad_input(result: Any, text: str, before: dict[str, Any], folder: Path, absent: tuple[Path, ...] = ()) -> str:
    """The contract for bad input on ``result`` (a CliRunner result): exit status 2, no uncaught exception and
    no traceback, exactly one non-empty output line, starting ``error:`` and holding ``text``; ``folder``
    unchanged since ``before`` (files and folders); none of ``absent`` exists. Returns the line."""
    out = result.output
    assert result.exit_code == 2, f"exit status {result.exit_code}, not 2: {out}"
    exc = result.exception
    assert exc is None or (isinstance(exc, SystemExit) and exc.code == 2), f"uncaught {exc!r}: {out}"
    assert "Traceback" not in out, out
    lines = [ln for ln in out.splitlines() if ln.strip()]
    assert len(lines) == 1, f"{len(lines)} lines, not one: {out}"
    assert lines[0].startswith("error:"), out
    assert text in lines[0], f"{text!r} not in {lines[0]!r}"
    after = snapshot(folder)
    changed = sorted(k for k in set(before) | set(after) if before.get(k) != after.get(k))
    assert not changed, f"written or changed: {changed[:5]}"
    for p in absent:
        assert not _exists(p), f"{p} exists"
    return lines[0]


@dataclass
class FakeResult:
    exit_code: int
    output: str
    exception: BaseException | None = field(default_factory=lambda: SystemExit(2))


def test_the_checker_fails_when_it_must(tmp_path: Path) -> None:
    """Each check of :func:`check_bad_input` on its own: a result that breaks only it must fail."""
    line = "error: grid.yaml: envs.e4: bad value\n"
    before = snapshot(tmp_path)
    assert check_bad_input(FakeResult(2, line), "envs.e4", before, tmp_path) == line.strip()  # the good one passes
    broken = {
        "exit 1": FakeResult(1, line),
        "exit 0": FakeResult(0, line, None),
        "uncaught exception": FakeResult(2, line, ValueError("boom")),
        "SystemExit(1)": FakeResult(2, line, SystemExit(1)),
        "traceback": FakeResult(2, line + 'Traceback (most recent call last):\n  File "x"\n'),
        "two lines": FakeResult(2, "note: first\n" + line),
        "not error:": FakeResult(2, "warning: grid.yaml: envs.e4: bad value\n"),
        "text missing": FakeResult(2, "error: grid.yaml: bad value\n"),
    }
    for name, result in broken.items():
        with pytest.raises(AssertionError):
            check_bad_input(result, "envs.e4", before, tmp_path)
            pytest.fail(f"the checker passed {name}")
    (tmp_path / "out" / "canonical").mkdir(parents=True)  # folders only, no file
    with pytest.raises(AssertionError, match="written"):
        check_bad_input(FakeResult(2, line), "envs.e4", before, tmp_path)
    before = snapshot(tmp_path)
    (tmp_path / "out" / "canonical" / "x.yaml").write_text("")
    with pytest.raises(AssertionError, match="written"):
        check_bad_input(FakeResult(2, line), "envs.e4", before, tmp_path)
    before = snapshot(tmp_path)
    (tmp_path / "out" / "canonical" / "x.yaml").write_text("changed")
    with pytest.raises(AssertionError, match="written"):
        check_bad_input(FakeResult(2, line), "envs.e4", before, tmp_path)
    before = snapshot(tmp_path)
    with pytest.raises(AssertionError, match="exists"):  # unchanged, but an --out that must not exist does
        check_bad_input(FakeResult(2, line), "envs.e4", before, tmp_path, absent=(tmp_path / "out",))


# -- the cases --------------------------------------------------------------------------------------------------
def grid_file(folder: Path, edit: Callable[[dict], None]) -> Path:
    raw = yaml.safe_load(DEFAULT_GRID.read_text())
    edit(raw)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "grid.yaml"
    path.write_text(yaml.safe_dump(raw, sort_keys=False))
    return path


def _set(key: str, value: Any) -> Callable[[dict], None]:
    def edit(raw: dict) -> None:
        raw[key] = value

    return edit


def _agent_key(raw: dict) -> None:
    raw["agents"]["a5"]["colour"] = "red"


def _env_key(raw: dict) -> None:
    raw["envs"]["e4"]["max_steps"] = 10


def _alias_bomb(head: str) -> str:
    """A YAML document of 10 ** 8 alias leaves in 9 lines (the "billion laughs")."""
    lines = [head, 'l0: &l0 ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    lines += [f"l{i}: &l{i} [{', '.join([f'*l{i - 1}'] * 10)}]" for i in range(1, 8)]
    return "\n".join(lines) + "\n"


@dataclass
class Case:
    argv: list[str]
    text: str  # the one line must hold it
    absent: tuple[Path, ...] = ()  # must not exist afterwards (an --out that bad input must not create)
    env: dict[str, str] = field(default_factory=dict)
    no_cuda: bool = False  # run as on a host without CUDA


def _splits(tmp: Path) -> Path:
    d = tmp / "splits" / "canonical"
    d.mkdir(parents=True, exist_ok=True)
    shutil.copy(REPO_ROOT / "splits" / "canonical" / "cross-domain.yaml", d / "cross-domain.yaml")
    return tmp / "splits"


def _run(tmp: Path, *extra: str, method: str = "hpt") -> list[str]:
    return ["run", "--method", method, "--splits", str(_splits(tmp)), "--out", str(tmp / "out"), *extra]


def _demos_not_utf8(tmp: Path) -> Case:
    demos = tmp / "demos"
    demos.mkdir()
    for stem in (f"a{i}_e{j}" for i in range(1, 6) for j in range(1, 6)):
        (demos / f"{stem}.h5").write_bytes(b"")
        (demos / f"{stem}.json").write_bytes(b'{"episodes": "\xff"}')
    return Case(_run(tmp, "--demos", str(demos), method="mlp"), "not UTF-8", (tmp / "out",))


def _init_garbage(tmp: Path) -> Case:
    garbage = tmp / "garbage.pth"
    garbage.write_bytes(b"\x80\x03not a checkpoint")
    return Case(_run(tmp, "--init", str(garbage)), "not a plain-tensor", (tmp / "out",))


def _split_not_utf8(tmp: Path) -> Case:
    split = tmp / "split.yaml"
    split.write_bytes(b"protocol: canonical\ngroup: \xff\xfe\n")
    return Case(["check-splits", str(split)], "not UTF-8")


# C. replay validates its input
def _h5(path: Path) -> Path:
    import h5py

    with h5py.File(path, "w") as f:
        f.create_dataset("traj_0/actions", data=np.zeros((2, 7), np.float32))
    return path


def _replay(path: Path, text: str) -> Case:
    return Case(["replay", "--traj-path", str(path)], text)


def _replay_random(tmp: Path) -> Case:
    path = tmp / "random.h5"
    path.write_bytes(bytes(np.random.default_rng(0).integers(0, 256, 4096, dtype=np.uint8)))
    return _replay(path, f"{path}: --traj-path: not an HDF5 file")


def _replay_folder(tmp: Path) -> Case:
    (tmp / "folder.h5").mkdir()
    return _replay(tmp / "folder.h5", f"{tmp / 'folder.h5'}: --traj-path: is a folder")


def _replay_no_json(tmp: Path) -> Case:
    return _replay(_h5(tmp / "a5_e4.h5"), "no a5_e4.json beside it")


def _replay_json_not_utf8(tmp: Path) -> Case:
    (tmp / "a5_e4.json").write_bytes(b'{"env_info": "\xff"}')
    return _replay(_h5(tmp / "a5_e4.h5"), f"{tmp / 'a5_e4.json'}: not UTF-8")


# D. a GPU sim backend on a host without CUDA
def _cuda_grid(tmp: Path) -> Path:
    return grid_file(tmp / "cuda", _set("sim_backend", "physx_cuda"))


def _cuda_collect(tmp: Path) -> Case:
    out = tmp / "demos"
    argv = ["collect", "--grid", str(_cuda_grid(tmp)), "--cells", "a1:e4", "--episodes", "1", "--out", str(out)]
    return Case(argv, "sim_backend: 'physx_cuda' simulates on a CUDA GPU", (out,), no_cuda=True)


def _cuda_experts(tmp: Path) -> Case:
    out = tmp / "experts"
    argv = ["experts", "--grid", str(_cuda_grid(tmp)), "--cells", "a1:e4", "--episodes", "1", "--out", str(out)]
    return Case(argv, "sim_backend: 'physx_cuda' simulates on a CUDA GPU", (out,), no_cuda=True)


def _cuda_grid_show(tmp: Path) -> Case:
    return Case(["grid", "--grid", str(_cuda_grid(tmp))], "sim_backend: 'physx_cuda'", no_cuda=True)


# E. files that are not UTF-8
def _report_metrics_not_utf8(tmp: Path) -> Case:
    run = tmp / "runs" / "canonical" / "cross-domain" / "hpt" / "seed0"
    run.mkdir(parents=True)
    (run / "metrics.json").write_bytes(b'{"complete": true, "method": "\xff"}')
    out = tmp / "report"
    return Case(
        ["report", "--runs", str(tmp / "runs"), "--out", str(out)], f"{run / 'metrics.json'}: not UTF-8", (out,)
    )


def _run_config_not_utf8(tmp: Path) -> Case:
    run = tmp / "out" / "canonical" / "cross-domain" / "expert" / "seed0"
    run.mkdir(parents=True)
    (run / "config.yaml").write_bytes(b"method: expert\nnote: \xff\n")
    (run / "eval_partial.json").write_text("{}")  # a folder that evaluated: its config is checked, not ignored
    return Case(_run(tmp, method="expert"), f"{run / 'config.yaml'}: config.yaml of an existing run folder: not UTF-8")


# F. recursion and size
def _grid_deep(tmp: Path) -> Case:
    path = tmp / "deep.yaml"
    path.write_text("[" * 100_000)
    return Case(["grid", "--grid", str(path)], f"{path}: refused: nested too deeply")


def _method_alias_bomb(tmp: Path) -> Case:
    folder = tmp / "methods"
    folder.mkdir()
    (folder / "bomb.yaml").write_text(_alias_bomb("method: bomb\nextends: mlp"))
    return Case(
        ["run", "--method", "bomb", "--out", str(tmp / "out")],
        f"{folder / 'bomb.yaml'}: refused: aliases expand it",
        (tmp / "out",),
        env={"MODP_BASELINES": str(folder)},
    )


def _split_alias_bomb(tmp: Path) -> Case:
    path = tmp / "bomb-split.yaml"
    path.write_text(_alias_bomb("protocol: canonical\ngroup: cross-domain"))
    return Case(["check-splits", str(path)], f"{path}: refused: aliases expand it")


def _grid_recursive_alias(tmp: Path) -> Case:
    path = tmp / "loop.yaml"
    path.write_text("name: &n [*n]\n")
    return Case(["grid", "--grid", str(path)], f"{path}: refused: an alias refers to the node that holds it")


def _simple(argv_of: Callable[[Path], list[str]], text: str, absent: Callable[[Path], tuple] = lambda t: ()):
    return lambda tmp: Case(argv_of(tmp), text, absent(tmp))


def _out(tmp: Path) -> tuple[Path, ...]:
    return (tmp / "out",)


CASES: dict[str, Callable[[Path], Case]] = {
    # 1. checks that used to come after the run folder was written
    "model n_heads": _simple(lambda t: _run(t, "--set", "model.n_heads=3"), "not divisible", _out),
    "model d_model": _simple(lambda t: _run(t, "--set", "model.d_model=0"), "model", _out),
    "batch size": _simple(lambda t: _run(t, "--set", "train.batch_size=0"), "train.batch_size", _out),
    "modp base size": _simple(lambda t: _run(t, "--set", "model.n_heads=3", method="modp"), "not divisible", _out),
    "modp option": _simple(
        lambda t: _run(t, "--set", "modp.num_prototypes=-4", method="modp"), "modp.num_prototypes", _out
    ),
    "init garbage": _init_garbage,
    # 2. tracebacks that are one line now
    "grid sim_backend": _simple(
        lambda t: ["grid", "--grid", str(grid_file(t / "g1", _set("sim_backend", "warp")))],
        "sim_backend: unknown sim backend 'warp'",
    ),
    "grid top key": _simple(lambda t: ["grid", "--grid", str(grid_file(t / "g2", _set("colour", "red")))], "colour"),
    "grid agent key": _simple(lambda t: ["grid", "--grid", str(grid_file(t / "g3", _agent_key))], "agents.a5.colour"),
    "grid env key": _simple(lambda t: ["grid", "--grid", str(grid_file(t / "g4", _env_key))], "envs.e4.max_steps"),
    "split not utf-8": _split_not_utf8,
    "demos json not utf-8": _demos_not_utf8,
    # 4. sweep: validated once, before the first run
    "sweep profile": _simple(
        lambda t: ["sweep", "--methods", "hpt", "--profile", "huge", "--out", str(t / "out")], "--profile", _out
    ),
    "sweep set": _simple(
        lambda t: ["sweep", "--methods", "hpt,modp", "--set", "train.nosuch=1", "--out", str(t / "out")],
        "train.nosuch",
        _out,
    ),
    # C. replay
    "replay missing": lambda t: _replay(t / "none.h5", f"{t / 'none.h5'}: --traj-path: no such file"),
    "replay random bytes": _replay_random,
    "replay folder": _replay_folder,
    "replay h5 without json": _replay_no_json,
    "replay json not utf-8": _replay_json_not_utf8,
    # D. sim_backend physx_cuda without CUDA
    "cuda grid": _cuda_grid_show,
    "cuda collect": _cuda_collect,
    "cuda experts": _cuda_experts,
    # E. not UTF-8
    "report metrics.json not utf-8": _report_metrics_not_utf8,
    "run config.yaml not utf-8": _run_config_not_utf8,
    # F. recursion and size
    "grid 100000 [": _grid_deep,
    "method alias bomb": _method_alias_bomb,
    "split alias bomb": _split_alias_bomb,
    "grid recursive alias": _grid_recursive_alias,
}


def _invoke(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, case: Case) -> Any:
    """``modp-bench ARGV`` in-process, from ``tmp_path`` (a default path is written there, where the snapshot
    sees it)."""
    monkeypatch.chdir(tmp_path)
    for k, v in case.env.items():
        monkeypatch.setenv(k, v)
    if case.no_cuda:
        import torch

        monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    return CliRunner().invoke(app, case.argv)


@pytest.mark.parametrize("name", list(CASES))
def test_bad_input_is_one_line_exit_2_and_writes_nothing(tmp_path: Path, monkeypatch, name: str) -> None:
    case = CASES[name](tmp_path)
    before = snapshot(tmp_path)
    r = _invoke(tmp_path, monkeypatch, case)
    check_bad_input(r, case.text, before, tmp_path, case.absent)


# H. output folders the file system refuses, for every command that writes one
def _make_read_only(folder: Path) -> Callable[[], None]:
    """Make ``folder`` unwritable (``chattr +i`` as root, who ignores permission bits); returns the undo, or
    skips the test where neither works."""
    if os.geteuid() == 0:
        r = subprocess.run(["chattr", "+i", str(folder)], capture_output=True)
        if r.returncode != 0:
            pytest.skip(f"running as root and chattr +i failed ({r.stderr.decode().strip()}): no read-only folder")

        def undo() -> None:
            subprocess.run(["chattr", "-i", str(folder)], check=False)

    else:
        folder.chmod(0o555)

        def undo() -> None:
            folder.chmod(0o755)

    try:
        (folder / "probe").write_text("")
    except OSError:
        return undo
    (folder / "probe").unlink()
    undo()
    pytest.skip("cannot make a read-only folder here")


def _out_path(tmp: Path, kind: str) -> tuple[Path, str]:
    """An --out of ``kind`` under ``tmp`` and the text its error line must hold."""
    if kind == "5000 characters":
        return tmp.joinpath(*["d" * 199] * 25), "path too long"
    if kind == "300-character name":
        return tmp / ("x" * 300) / "out", "a folder or file name of 300 characters"
    if kind == "a file":
        (tmp / "afile").write_text("not a folder\n")
        return tmp / "afile", "is a file, not a folder"
    ro = tmp / "ro"
    ro.mkdir()
    (ro / "kept.txt").write_text("kept\n")
    return ro, "cannot write"


def _fs_argv(tmp: Path, command: str, out: Path) -> list[str]:
    if command == "run":  # the expert trains nothing: no demonstrations needed to reach the run folder
        return ["run", "--method", "expert", "--splits", str(_splits(tmp)), "--out", str(out)]
    if command in ("collect", "experts"):
        return [command, "--cells", "a1:e4", "--episodes", "1", "--out", str(out)]
    if command == "collect metaworld":
        return ["collect", "--suite", "metaworld", "--tasks", "door-open-v3", "--episodes", "1", "--out", str(out)]
    if command == "report":  # one unfinished run: listed, and the leaderboard is written
        (tmp / "runs" / "canonical" / "cross-domain" / "hpt" / "seed0").mkdir(parents=True, exist_ok=True)
        return ["report", "--runs", str(tmp / "runs"), "--out", str(out)]
    if command == "sweep":
        return ["sweep", "--methods", "expert", "--groups", "cross-domain", "--seeds", "0", "--out", str(out)]
    if command == "bench":
        return ["bench", "train", "--steps", "1", "--methods", "mlp", "--out", str(out)]
    return ["make-splits", "--out", str(out)]


@pytest.mark.parametrize("kind", ["5000 characters", "300-character name", "a file", "read-only"])
@pytest.mark.parametrize(
    "command", ["run", "collect", "collect metaworld", "report", "make-splits", "experts", "sweep", "bench"]
)
def test_an_out_the_file_system_refuses_is_one_line(tmp_path: Path, monkeypatch, command: str, kind: str) -> None:
    out, text = _out_path(tmp_path, kind)
    argv = _fs_argv(tmp_path, command, out)
    undo = _make_read_only(out) if kind == "read-only" else None
    try:
        before = snapshot(tmp_path)
        r = _invoke(tmp_path, monkeypatch, Case(argv, text))
        line = check_bad_input(r, text, before, tmp_path, () if kind in ("a file", "read-only") else (out,))
    finally:
        if undo is not None:
            undo()
    assert "--out" in line and str(out)[:60] in line, line  # names the path (a long one by its head) and option


# -- the rest of the classes, which are not one CLI call each --------------------------------------------------
@pytest.mark.sim
def test_a_control_mode_the_robot_lacks_is_one_line(tmp_path: Path) -> None:
    path = grid_file(tmp_path, _set("control_mode", "pd_joint_nope"))
    r = CliRunner().invoke(app, ["grid", "--grid", str(path), "--check"])
    out = " ".join(r.output.split())
    assert r.exit_code == 2 and "control_mode: cannot build" in out and "pd_joint_nope" in out, r.output
    assert "Traceback" not in r.output


@pytest.mark.parametrize(
    ("override", "field"),
    [
        ("eval.episodes=0", "eval.episodes"),
        ("eval.parallel_envs=0", "eval.parallel_envs"),
        ("eval.stop_at_success=3", "eval.stop_at_success"),
        ("eval.chunk_execution=last", "eval.chunk_execution"),
        ("eval.ensemble_decay=nan", "eval.ensemble_decay"),
        ("data.val_episodes=-1", "data.val_episodes"),
    ],
)
def test_typed_eval_and_data_sections(tmp_path: Path, monkeypatch, override: str, field: str) -> None:
    case = Case(["run", "--method", "mlp", "--set", override, "--out", str(tmp_path / "out")], f"{field}:")
    before = snapshot(tmp_path)
    check_bad_input(_invoke(tmp_path, monkeypatch, case), case.text, before, tmp_path, (tmp_path / "out",))


@pytest.mark.parametrize(
    ("argv", "folder"),
    [
        (["report"], "results/runs"),
        (["report", "--suite", "metaworld"], "results/metaworld/runs"),
        (["run", "--method", "hpt"], "splits/canonical/cross-domain.yaml"),
        (["run", "--suite", "metaworld", "--method", "hpt", "--tasks", "door-open-v3"], "data/metaworld"),
    ],
)
def test_default_folders_resolve_under_the_current_folder(tmp_path: Path, monkeypatch, argv, folder) -> None:
    """One rule for every default path, both suites (docs/architecture.md, "Default paths"): the current folder,
    never the installed tree; the error names the folder as the user would type it, and nothing is written."""
    r = _invoke(tmp_path, monkeypatch, Case(argv, ""))
    line = check_bad_input(r, f"error: {folder}:", {}, tmp_path)
    assert line.startswith(f"error: {folder}:"), line


def test_a_checkpoint_that_holds_code_is_refused_in_one_line(tmp_path: Path, monkeypatch) -> None:
    """--init with a pickle that would run code on load: one line, and never the advice to load it unsafely."""
    import torch

    path = tmp_path / "code.pth"
    torch.save({"trunk.blocks.0.attn": shutil.rmtree}, path)
    case = Case(_run(tmp_path, "--init", str(path)), "not a plain-tensor checkpoint", (tmp_path / "out",))
    before = snapshot(tmp_path)
    line = check_bad_input(_invoke(tmp_path, monkeypatch, case), case.text, before, tmp_path, case.absent)
    assert "weights_only" not in line


# D. doctor
def test_doctor_names_vk_icd_filenames_when_vulkan_fails(tmp_path: Path) -> None:
    """A set VK_ICD_FILENAMES that points nowhere is the cause to name, not a missing Mesa."""
    from modp_bench.doctor import check_vulkan

    bad = str(tmp_path / "nosuch_icd.json")
    c = check_vulkan(timeout=120, env={**os.environ, "VK_ICD_FILENAMES": bad})
    assert not c.ok, c
    assert "VK_ICD_FILENAMES" in c.fix and bad in c.fix and "mesa" not in c.fix.lower(), c.fix


def test_doctor_flags_a_gpu_sim_backend_without_cuda(tmp_path: Path, monkeypatch) -> None:
    import torch

    from modp_bench.doctor import check_sim_backend_here

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    c = check_sim_backend_here(_cuda_grid(tmp_path))
    assert not c.ok and "CUDA" in c.detail and "physx_cpu" in c.fix, c
    assert check_sim_backend_here(None).ok  # the packaged grid simulates on the CPU


# E. a damaged progress.json of a partial collection
def test_a_progress_file_that_is_not_utf8_is_damage_not_a_dead_end(tmp_path: Path) -> None:
    """``progress.json`` is written atomically: bytes that are not UTF-8 (or not JSON) are outside damage. The
    cell is inspected as ``damaged`` (collect starts it over), never as an error every rerun repeats."""
    from modp_bench.data.collect import inspect_cell
    from modp_bench.grid.config import load_grid

    grid = load_grid()
    partial = tmp_path / "demos" / "a5_e4.partial"
    partial.mkdir(parents=True)
    for raw in (b'{"format": "\xff\xfe"}', b'{"format": "modp', b""):
        (partial / "progress.json").write_bytes(raw)
        assert inspect_cell(grid, "a5", "e4", tmp_path / "demos", 2, 1) == "damaged", raw
    (partial / "progress.json").write_text('{"format": "other"}')  # readable but foreign: still refused
    with pytest.raises(BenchError, match="partial collection made with format"):
        inspect_cell(grid, "a5", "e4", tmp_path / "demos", 2, 1)


@pytest.mark.sim
def test_a_damaged_partial_collection_is_found_before_work_and_recovered(tmp_path: Path) -> None:
    """Item 3 of the bad-input classes: a killed collect left a truncated chunk in its ``.partial`` folder. The
    rerun finds it before simulating, says so in one line, drops it, collects it again and completes the cell.
    Then the same for a ``progress.json`` that is not UTF-8: one line, the cell started over and completed."""
    from io import StringIO

    from rich.console import Console

    from modp_bench.data.collect import collect_cell, collect_cmd
    from modp_bench.data.store import load_cell_episodes

    out = tmp_path / "demos"
    with pytest.raises(KeyboardInterrupt):
        collect_cell(None, "a5", "e4", 2, str(out), 1, stop_after_chunks=1)
    chunk = out / "a5_e4.partial" / "chunk_0000.h5"
    chunk.write_bytes(chunk.read_bytes()[:100])
    log = StringIO()
    res = collect_cmd(cells="a5:e4", episodes=2, out=out, chunk_size=1, console=Console(file=log, width=200))
    lines = [ln for ln in log.getvalue().splitlines() if "damaged chunk" in ln]
    assert len(lines) == 1 and "a5_e4.partial" in lines[0] and "Traceback" not in log.getvalue()
    assert res[0].status == "collected" and not (out / "a5_e4.partial").exists()
    assert len(load_cell_episodes(out, "a5", "e4")) == 2 and not list(out.rglob("*.tmp*"))
    reference = (out / "a5_e4.h5").read_bytes()

    again = tmp_path / "again"
    with pytest.raises(KeyboardInterrupt):
        collect_cell(None, "a5", "e4", 2, str(again), 1, stop_after_chunks=1)
    (again / "a5_e4.partial" / "progress.json").write_bytes(b'{"format": "\xff\xfe\x00"}')
    log = StringIO()
    res = collect_cmd(cells="a5:e4", episodes=2, out=again, chunk_size=1, console=Console(file=log, width=200))
    lines = [ln for ln in log.getvalue().splitlines() if "progress.json" in ln]
    assert len(lines) == 1 and "damaged" in lines[0] and "a5_e4.partial" in lines[0], log.getvalue()
    assert res[0].status == "collected" and not (again / "a5_e4.partial").exists()
    assert len(load_cell_episodes(again, "a5", "e4")) == 2 and not list(again.rglob("*.tmp*"))
    assert json.loads((again / "a5_e4.json").read_text())["modp"]["episodes"] == 2
    assert len((again / "a5_e4.h5").read_bytes()) == len(reference)  # the same seeds, collected again


# B. a policy that outputs NaN
NAN_POLICY_PY = """
from dataclasses import dataclass

import torch
from torch import nn

from modp_bench.models.keyed import chunk_output, keyed_heads, keyed_modules, mean_cell_loss
from modp_bench.policies import register_policy


@dataclass
class NanConfig:
    horizon: int = 1
    width: int = 8
    smooth_l1_beta: float = 0.05
    nan_after: int = 3  # training losses computed before the output turns NaN


class NanPolicy(nn.Module):
    def __init__(self, cfg, agent_dims, env_dims, action_dims, sharing=None):
        super().__init__()
        self.cfg, self.action_dims, self.calls = cfg, dict(action_dims), 0
        w = cfg.width
        self.agent_in = keyed_modules(agent_dims, sharing and sharing["agent"], lambda d: nn.Linear(d, w))
        self.env_in = keyed_modules(env_dims, sharing and sharing["env"], lambda d: nn.Linear(d, w))
        self.heads = keyed_heads(action_dims, sharing and sharing["heads"], cfg.horizon, lambda n: nn.Linear(w, n))

    def forward(self, agent_obs, env_obs, agent, env):
        h = torch.relu(self.agent_in[agent](agent_obs) + self.env_in[env](env_obs))
        out = chunk_output(self.heads[agent](h), self.cfg.horizon, self.action_dims[agent])
        return out * float("nan") if self.calls > self.cfg.nan_after else out

    def compute_loss(self, batches):
        if self.training:
            self.calls += 1
        preds = [self(b["agent_obs"], b["env_obs"], b["agent"], b["env"]) for b in batches]
        return mean_cell_loss(preds, batches, self.cfg.smooth_l1_beta)


@register_policy("nan-linear", NanConfig)
def build(cfg, dims, sharing):
    return NanPolicy(cfg, *dims, sharing=sharing)
"""


@pytest.fixture
def nan_method(tmp_path: Path, monkeypatch) -> Path:
    """A plugin method (docs/plugins.md) whose policy outputs NaN from its 4th training step on."""
    d = tmp_path / "my_methods"
    d.mkdir()
    (d / "nan_policy.py").write_text(NAN_POLICY_PY)
    method = {
        "method": "nanpol",
        "policy": "nan-linear",
        "plugin": "nan_policy.py",
        "extends": "mlp",
        "description": "a policy whose output turns NaN",
        "model_size": "default",
        "model_sizes": {"default": {"horizon": 1, "width": 8, "smooth_l1_beta": 0.05, "nan_after": 3}},
    }
    (d / "nanpol.yaml").write_text(yaml.safe_dump(method, sort_keys=False))
    monkeypatch.setenv("MODP_BASELINES", str(d))
    return d


def _episodes() -> dict[tuple[str, str], list]:
    rng = np.random.default_rng(0)
    return {
        cell: [
            Ep(rng.normal(size=(8, 5)), rng.normal(size=(8, 4)), np.tanh(rng.normal(size=(8, 3))), s) for s in range(3)
        ]
        for cell in (("a4", "e4"), ("a5", "e4"))
    }


def test_training_stops_at_the_first_nan_and_the_run_folder_says_so(tmp_path: Path, nan_method: Path) -> None:
    """The plugin's policy turns NaN at its 4th training step: training stops there with one line naming the step
    and the likely causes, before the update (the checkpoint of step 2 stays, finite), and failed.json records it;
    no metrics.json, no checkpoint.pt.tmp. A rerun resumes from that checkpoint and stops again (a fresh policy
    object: NaN at its 4th step, step 6), failed.json then says so."""
    import torch

    from modp_bench.data.dataset import ChunkDataset
    from modp_bench.methods import resolve_method
    from modp_bench.policies import build_policy_model
    from modp_bench.train import CHECKPOINT, FAILED, TrainConfig, load_checkpoint, train

    resolve_method("nanpol", "quick")  # loads the plugin, as a run does
    ds = ChunkDataset(_episodes(), horizon=1, val_episodes=1)
    model = {"horizon": 1, "width": 8, "smooth_l1_beta": 0.05, "nan_after": 3}
    cfg = TrainConfig.from_dict(
        {"steps": 10, "batch_size": 8, "warmup_steps": 1, "log_every": 1, "val_every": 100, "ckpt_every": 2}
    )
    run_dir = tmp_path / "run"
    for nan_step, ckpt_step in ((4, 2), (6, 4)):
        torch.manual_seed(0)
        policy = build_policy_model("nan-linear", model, ds.dims(), None)
        with pytest.raises(BenchError) as err:
            train(policy, ds, cfg, run_dir, progress=False)
        line = f"error: {err.value}"
        assert "\n" not in line and f"step {nan_step}" in line and "nan" in line, line
        assert "lr" in line and "NaN" in line and "normalisation" in line, line
        failed = json.loads((run_dir / FAILED).read_text())
        assert failed["step"] == nan_step and failed["reason"] == "non-finite training loss", failed
        ckpt = load_checkpoint(run_dir / CHECKPOINT)
        assert ckpt["step"] == ckpt_step and all(torch.isfinite(v).all() for v in ckpt["model"].values())
        assert not (run_dir / "metrics.json").exists() and not list(run_dir.glob("*.tmp"))
        assert all(torch.isfinite(p).all() for p in policy.parameters())  # the NaN step was never applied


@pytest.mark.sim
def test_a_nan_run_stops_in_one_line_and_evaluates_nothing(tiny, nan_method: Path) -> None:
    """End to end: ``run`` of the NaN plugin on the tiny sub-grid exits 2 with one line naming the step; the run
    folder holds failed.json and no metrics.json, and no evaluation file (nothing ran on NaN actions)."""
    collect_tiny(tiny, "a4:e4,a4:e5,a5:e4")
    r = run_cli(*run_args(tiny, "nanpol"), *TINY_TRAIN)
    errors = [ln for ln in r.stderr.splitlines() if ln.startswith("error:")]
    assert r.returncode == 2 and len(errors) == 1 and "Traceback" not in r.stderr, r.stderr[-3000:]
    assert "step 4" in errors[0] and "failed.json" in errors[0], errors
    run = tiny["out"] / "canonical" / "cross-domain" / "nanpol" / "seed0"
    assert json.loads((run / "failed.json").read_text())["step"] == 4
    assert not (run / "metrics.json").exists() and not list(run.glob("eval*")) and not list(run.glob("*.tmp"))
    rep = run_cli("report", "--runs", str(tiny["out"]), "--out", str(tiny["out"] / "report"))
    assert rep.returncode == 0, rep.stderr[-3000:]
    assert "failed at step 4" in (tiny["out"] / "report" / "leaderboard.md").read_text()


# G. signals and concurrency
def test_a_run_folder_is_locked_while_a_run_writes_it(tmp_path: Path) -> None:
    """``lock_run_dir``: a second holder (another process, or the same one) gets one BenchError naming the lock
    file and the holder's pid; a killed holder releases it; leaving removes the lock file and the folders the
    lock created (so a run that wrote nothing leaves nothing)."""
    from modp_bench.run_folder import LOCK, lock_run_dir

    run_dir = tmp_path / "runs" / "canonical" / "cross-domain" / "hpt" / "seed0"
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys, time\nfrom modp_bench.run_folder import lock_run_dir\n"
            f"with lock_run_dir({str(run_dir)!r}):\n    print('locked', flush=True)\n    time.sleep(120)\n",
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "locked"
        with pytest.raises(BenchError) as err:
            with lock_run_dir(run_dir):
                pytest.fail("took a lock another process holds")
        line = str(err.value)
        assert f"pid {holder.pid}" in line and str(run_dir / LOCK) in line and "\n" not in line, line
    finally:
        holder.kill()  # SIGKILL: no clean-up ran, run.lock stays behind, unlocked
        holder.wait()
    assert (run_dir / LOCK).exists()
    with lock_run_dir(run_dir) as lock:
        assert f"pid {os.getpid()}" in lock.read_text()
        with pytest.raises(BenchError, match=f"pid {os.getpid()}"):  # not re-entrant, even in one process
            with lock_run_dir(run_dir):
                pass
    assert not (run_dir / LOCK).exists()  # the folder existed (the killed holder made it): it stays
    fresh = tmp_path / "fresh" / "seed0"
    with lock_run_dir(fresh):
        assert fresh.is_dir()
    assert not (tmp_path / "fresh").exists()  # nothing written: the folders it made are gone again
    with lock_run_dir(fresh):
        (fresh / "config.yaml").write_text("x: 1\n")
    assert sorted(p.name for p in fresh.iterdir()) == ["config.yaml"]


def test_a_second_run_into_a_locked_folder_is_one_line(tmp_path: Path, monkeypatch) -> None:
    """``modp-bench run`` into a folder another run holds: one line naming the holder's pid, exit 2, nothing
    written (needs run.py / pipeline.py to take :func:`lock_run_dir`)."""
    import inspect

    import modp_bench.pipeline
    import modp_bench.run
    from modp_bench.run_folder import lock_run_dir

    if "lock_run_dir" not in inspect.getsource(modp_bench.pipeline) + inspect.getsource(modp_bench.run):
        pytest.skip("run does not take lock_run_dir yet (the lead wires it into pipeline.run)")
    run_dir = tmp_path / "out" / "canonical" / "cross-domain" / "expert" / "seed0"
    argv = _run(tmp_path, method="expert")
    with lock_run_dir(run_dir):
        before = snapshot(tmp_path)
        r = _invoke(tmp_path, monkeypatch, Case(argv, f"pid {os.getpid()}"))
        check_bad_input(r, f"pid {os.getpid()}", before, tmp_path)


def _descendants(pid: int) -> set[int]:
    out, todo = set(), [pid]
    while todo:
        p = todo.pop()
        for task in Path(f"/proc/{p}/task").glob("*"):
            try:
                kids = [int(k) for k in (task / "children").read_text().split()]
            except OSError:
                continue
            todo += [k for k in kids if k not in out]
            out.update(kids)
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state not in ("Z", "X")


def _sigterm_when(cmd: list[str], env: dict, ready, command: str) -> None:
    """Start ``cmd``, wait until ``ready(parent)``, send the parent SIGTERM: it exits 143 with the one line saying
    that ``command`` forwarded it to 2 workers, and none of its processes is left running."""
    parent = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 300
    while not ready(parent):
        assert parent.poll() is None and time.monotonic() < deadline, parent.communicate()
        time.sleep(0.2)
    workers = _descendants(parent.pid)
    assert len(workers) >= 2, workers
    parent.send_signal(signal.SIGTERM)
    _out, err = parent.communicate(timeout=120)
    assert parent.returncode == 143 and "Traceback" not in err, err[-3000:]
    assert f"{command}: SIGTERM, sent on to 2 worker(s)" in err, err[-3000:]
    deadline = time.monotonic() + 30
    while any(_alive(p) for p in workers) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not [p for p in workers if _alive(p)], "processes still running after the parent's SIGTERM"


@pytest.mark.sim
def test_sigterm_to_a_parallel_collect_stops_its_workers_and_leaves_resumable_state(tiny) -> None:
    """``kill -TERM`` to ``collect --workers 2``: the parent forwards it, every worker stops (none keeps
    simulating), the parent exits 143 with one line saying so; the rerun of the same command completes."""
    if not Path(f"/proc/{os.getpid()}/task/{os.getpid()}/children").exists():
        pytest.skip("needs /proc/<pid>/task/<tid>/children to find the workers")
    demos = tiny["demos"]
    cmd = [
        sys.executable, "-m", "modp_bench", "collect", "--workers", "2", "--cells", "a4:e4,a5:e4",
        "--episodes", "60", "--out", str(demos), "--grid", str(tiny["grid"]),
    ]  # fmt: skip
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MODP_THREADS": "1"}
    progress = [demos / "a4_e4.partial" / "progress.json", demos / "a5_e4.partial" / "progress.json"]
    _sigterm_when(cmd, env, lambda _: all(p.exists() for p in progress), "collect")  # both workers collecting
    assert not (demos / "a4_e4.json").exists() or not (demos / "a5_e4.json").exists()  # stopped mid-work
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    for stem in ("a4_e4", "a5_e4"):
        assert json.loads((demos / f"{stem}.json").read_text())["modp"]["episodes"] == 60
        assert not (demos / f"{stem}.partial").exists()


@pytest.mark.sim
def test_sigterm_to_a_parallel_experts_run_stops_its_workers_and_writes_nothing(tiny, tmp_path: Path) -> None:
    """``kill -TERM`` to ``experts --workers 2``: forwarded to both workers, exit 143 with one line, no worker
    left simulating, and no experts.md / experts.csv of a half-done run."""
    if not Path(f"/proc/{os.getpid()}/task/{os.getpid()}/children").exists():
        pytest.skip("needs /proc/<pid>/task/<tid>/children to find the workers")
    out = tmp_path / "experts"
    cmd = [
        sys.executable, "-m", "modp_bench", "experts", "--workers", "2", "--cells", "a4:e4,a5:e4",
        "--episodes", "200", "--out", str(out), "--grid", str(tiny["grid"]),
    ]  # fmt: skip
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MODP_THREADS": "1"}
    started: list[float] = []

    def ready(parent) -> bool:  # the queue's manager and the two workers (spawned on submit), then 2 s of work
        if not started and len(_descendants(parent.pid)) >= 3:
            started.append(time.monotonic())
        return bool(started) and time.monotonic() - started[0] > 2

    _sigterm_when(cmd, env, ready, "experts")
    assert not (out / "experts.md").exists() and not (out / "experts.csv").exists()


# -- values the environment, the seed list, a trunkless policy or a hand-edited metrics.json bring -----------------
def test_a_bad_modp_threads_is_one_line_before_any_command(tmp_path: Path) -> None:
    for value in ("0", "-1", "abc"):
        env = {**os.environ, "MODP_THREADS": value}
        env.pop("OMP_NUM_THREADS", None)
        r = subprocess.run(
            [sys.executable, "-m", "modp_bench", "make-splits", "--out", str(tmp_path / "s")],
            env=env,
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
        assert r.stderr.strip().splitlines() == [f"error: MODP_THREADS: must be a positive integer, got {value!r}"]
        assert not (tmp_path / "s").exists()


def test_a_huge_seed_list_is_refused_before_it_is_built(tmp_path: Path) -> None:
    out = tmp_path / "runs"
    before = snapshot(tmp_path)
    t0 = time.perf_counter()
    r = CliRunner().invoke(app, ["sweep", "--seeds", "0-99999999", "--out", str(out)])
    check_bad_input(r, "--seeds: '0-99999999': more than 1000 seeds", before, tmp_path, absent=(out,))
    assert time.perf_counter() - t0 < 60  # refused, not enumerated (a hang here was the failure)
    r = CliRunner().invoke(app, ["sweep", "--seeds", "3-1", "--out", str(out)])
    check_bad_input(r, "is not a seed or a range", before, tmp_path, absent=(out,))


@pytest.mark.parametrize(
    ("option", "text"),
    [
        (["--freeze-trunk"], "--freeze-trunk: --freeze-trunk fixes a pretrained trunk: give --init PATH"),
        (["--init", "x.pt"], "mlp.yaml: --init: policy 'mlp' has no trunk"),
        (["--init", "x.pt", "--freeze-trunk"], "mlp.yaml: --init: policy 'mlp' has no trunk"),
    ],
)
def test_a_trunk_option_on_a_policy_without_a_trunk_is_one_line(tmp_path: Path, option: list[str], text: str) -> None:
    out = tmp_path / "runs"
    ckpt = tmp_path / "x.pt"
    import torch

    torch.save({"trunk.blocks.0.norm_1.weight": torch.ones(4)}, ckpt)
    argv = [a if a != "x.pt" else str(ckpt) for a in option]
    before = snapshot(tmp_path)
    r = CliRunner().invoke(app, ["run", "--method", "mlp", "--out", str(out), *argv])
    check_bad_input(r, text, before, tmp_path, absent=(out,))


def test_a_metrics_json_that_contradicts_its_own_episode_records_is_refused(tmp_path: Path) -> None:
    runs = tmp_path / "runs"
    d = runs / "canonical" / "cross-domain" / "hpt" / "seed0"
    d.mkdir(parents=True)
    cell = {"episodes": 3, "successes_once": 3, "successes_at_end": 3, "success_once": 1.0, "success_at_end": 1.0}
    metrics = {"suite": "grid", "method": "hpt", "group": "cross-domain", "protocol": "canonical", "seed": 0,
               "grid_hash": "g", "split_hash": "s", "cells": {"a4:e5": cell}, "avg_success_once": 1.0,
               "provenance": {}, "complete": True}  # fmt: skip
    (d / "metrics.json").write_text(json.dumps(metrics))
    records = {**cell, "successes_once": 0, "successes_at_end": 0, "success_once": 0.0, "success_at_end": 0.0}
    (d / "eval_cells.json").write_text(json.dumps({"episodes": 3, "cells": {"a4:e5": records}}))
    out = tmp_path / "out"
    before = snapshot(tmp_path)
    r = CliRunner().invoke(app, ["report", "--runs", str(runs), "--out", str(out)])
    line = check_bad_input(r, "cells.a4:e5.successes_once: 3 in metrics.json but 0", before, tmp_path, absent=(out,))
    assert "metrics.json" in line


def test_every_set_example_in_readme_and_docs_is_accepted() -> None:
    """Each ``--set key=value`` that README.md or docs/ shows resolves and type-checks for a method it applies to."""
    import re

    from modp_bench.methods import check_config, resolve_method

    texts = [REPO_ROOT / "README.md", *sorted((REPO_ROOT / "docs").glob("*.md"))]
    examples = sorted({m for p in texts for m in re.findall(r"--set ([a-z][\w.]*)=([^\s`'\")\]<]+)", p.read_text())})
    assert len(examples) >= 10, examples
    for key, value in examples:
        if key.startswith("eval.max_steps") or value.isupper():
            continue  # MetaWorld's own evaluation key (tests/test_metaworld.py); a placeholder such as SIZE
        errors = []
        for method in ("modp", "hpt", "mlp"):
            try:
                raw, path = resolve_method(method, "quick", overrides={key: value})
                check_config(raw, path)
                break
            except BenchError as exc:
                errors.append(str(exc))
        else:
            raise AssertionError(f"--set {key}={value} is refused by every method: {errors}")
