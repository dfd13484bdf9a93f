"""Bad input never costs a retry: exit status 2, one line naming the file and the field, no traceback, and the
output folder exactly as before (nothing written)."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from modp_bench.cli import app
from modp_bench.grid.config import DEFAULT_GRID
from modp_bench.runtime import REPO_ROOT


def snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def grid_file(tmp_path: Path, edit) -> Path:
    raw = yaml.safe_load(DEFAULT_GRID.read_text())
    edit(raw)
    path = tmp_path / "grid.yaml"
    path.write_text(yaml.safe_dump(raw, sort_keys=False))
    return path


def _set(key, value):
    def edit(raw):
        raw[key] = value

    return edit


def _agent_key(raw):
    raw["agents"]["a5"]["colour"] = "red"


def _env_key(raw):
    raw["envs"]["e4"]["max_steps"] = 10


def _cases(tmp_path: Path) -> dict[str, tuple[list[str], str]]:
    """name -> (argv, text the one-line message must hold)."""
    garbage = tmp_path / "garbage.pth"
    garbage.write_bytes(b"\x80\x03not a checkpoint")
    split = tmp_path / "split.yaml"
    split.write_bytes(b"protocol: canonical\ngroup: \xff\xfe\n")
    demos = tmp_path / "demos"
    demos.mkdir()
    for stem in (f"a{i}_e{j}" for i in range(1, 6) for j in range(1, 6)):
        (demos / f"{stem}.h5").write_bytes(b"")
        (demos / f"{stem}.json").write_bytes(b'{"episodes": "\xff"}')
    runs = ["--out", str(tmp_path / "out")]
    return {
        # 1. checks that used to come after the run folder was written
        "model n_heads": (["run", "--method", "hpt", "--set", "model.n_heads=3", *runs], "not divisible"),
        "model d_model": (["run", "--method", "hpt", "--set", "model.d_model=0", *runs], "model: cannot build hpt"),
        "batch size": (["run", "--method", "hpt", "--set", "train.batch_size=0", *runs], "train.batch_size"),
        "modp base size": (["run", "--method", "modp", "--set", "model.n_heads=3", *runs], "not divisible"),
        "modp option": (["run", "--method", "modp", "--set", "modp.num_prototypes=-4", *runs], "modp.num_prototypes"),
        "init garbage": (["run", "--method", "hpt", "--init", str(garbage), *runs], "not a plain-tensor"),
        # 2. tracebacks that are one line now
        "grid sim_backend": (
            ["grid", "--grid", str(grid_file(tmp_path / "g1", _set("sim_backend", "warp")))],
            "sim_backend: unknown sim backend 'warp'",
        ),
        "grid top key": (["grid", "--grid", str(grid_file(tmp_path / "g2", _set("colour", "red")))], "colour"),
        "grid agent key": (["grid", "--grid", str(grid_file(tmp_path / "g3", _agent_key))], "agents.a5.colour"),
        "grid env key": (["grid", "--grid", str(grid_file(tmp_path / "g4", _env_key))], "envs.e4.max_steps"),
        "split not utf-8": (["check-splits", str(split)], "not UTF-8"),
        "demos json not utf-8": (
            ["run", "--method", "mlp", "--demos", str(demos), "--splits", str(tmp_path / "splits"), *runs],
            "not UTF-8",
        ),
        # 4. sweep: validated once, before the first run
        "sweep profile": (["sweep", "--methods", "hpt", "--profile", "huge", *runs], "--profile"),
        "sweep set": (["sweep", "--methods", "hpt,modp", "--set", "train.nosuch=1", *runs], "train.nosuch"),
    }


CASE_NAMES = [
    "model n_heads",
    "model d_model",
    "batch size",
    "modp base size",
    "modp option",
    "init garbage",
    "grid sim_backend",
    "grid top key",
    "grid agent key",
    "grid env key",
    "split not utf-8",
    "demos json not utf-8",
    "sweep profile",
    "sweep set",
]


@pytest.mark.parametrize("name", CASE_NAMES)
def test_bad_input_is_one_line_exit_2_and_writes_nothing(tmp_path: Path, name: str) -> None:
    for d in ("g1", "g2", "g3", "g4"):
        (tmp_path / d).mkdir()
    tiny_splits = tmp_path / "splits" / "canonical"
    tiny_splits.mkdir(parents=True)
    shutil.copy(REPO_ROOT / "splits" / "canonical" / "cross-domain.yaml", tiny_splits / "cross-domain.yaml")
    argv, text = _cases(tmp_path)[name]
    before = snapshot(tmp_path)
    r = CliRunner().invoke(app, argv)
    out = " ".join(r.output.split())
    assert r.exit_code == 2, (name, r.output)
    assert text in out and out.startswith("error:"), (name, r.output)
    assert "Traceback" not in r.output and r.exception is None or isinstance(r.exception, SystemExit)
    assert snapshot(tmp_path) == before, name  # nothing written, nothing changed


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
def test_typed_eval_and_data_sections(tmp_path: Path, override: str, field: str) -> None:
    out = tmp_path / "out"
    r = CliRunner().invoke(app, ["run", "--method", "mlp", "--set", override, "--out", str(out)])
    assert r.exit_code == 2 and f"{field}:" in " ".join(r.output.split()), r.output
    assert not out.exists()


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
    monkeypatch.chdir(tmp_path)
    r = CliRunner().invoke(app, argv)
    out = " ".join(r.output.split())
    assert r.exit_code == 2 and out.startswith(f"error: {folder}:"), r.output
    assert "Traceback" not in r.output and not any(tmp_path.iterdir())


def test_a_checkpoint_that_holds_code_is_refused_in_one_line(tmp_path: Path) -> None:
    """--init with a pickle that would run code on load: one line, and never the advice to load it unsafely."""
    import torch

    path = tmp_path / "code.pth"
    torch.save({"trunk.blocks.0.attn": shutil.rmtree}, path)
    out_dir = tmp_path / "out"
    r = CliRunner().invoke(app, ["run", "--method", "hpt", "--init", str(path), "--out", str(out_dir)])
    out = " ".join(r.output.split())
    assert r.exit_code == 2 and "not a plain-tensor checkpoint" in out and "weights_only" not in out, r.output
    assert len(r.output.strip().splitlines()) <= 3 and not out_dir.exists()


@pytest.mark.sim
def test_a_damaged_partial_collection_is_found_before_work_and_recovered(tmp_path: Path) -> None:
    """Item 3 of the bad-input classes: a killed collect left a truncated chunk in its ``.partial`` folder. The
    rerun finds it before simulating, says so in one line, drops it, collects it again and completes the cell."""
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
