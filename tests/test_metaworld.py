"""MetaWorld MT21 suite (paper Table 1): task mapping, demonstrations store, and a tiny collect -> run -> report
on two tasks through the real CLI."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from helpers import run_cli, stable

from modp_bench.errors import BenchError
from modp_bench.metaworld_suite import tasks as mt

# Only the tests that import MetaWorld / MuJoCo carry the `metaworld` marker: the task tables, the recipe, the obs
# split and the CLI's argument errors are pure Python and belong to the quick subset.

REPO = Path(__file__).resolve().parents[1]
TWO = "door-open-v3,hand-insert-v3"


# ---- tasks ----------------------------------------------------------------------------------------------------


def test_table1_has_21_tasks_mapped_one_to_one_to_v3():
    assert len(mt.PAPER_TASKS) == 21 == len(set(mt.MT21))
    for paper, v3 in mt.PAPER_TO_V3.items():
        assert paper.endswith("-v2") and v3 == paper[:-3] + "-v3"
    assert set(mt.PAPER_TABLE1) == set(mt.PAPER_TASKS)


@pytest.mark.metaworld
def test_every_task_exists_in_metaworld_with_a_scripted_policy():
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS
    from metaworld.policies import ENV_POLICY_MAP

    mt.check_installed(mt.MT21)
    assert set(mt.MT21) <= set(ALL_V3_ENVIRONMENTS) and set(mt.MT21) <= set(ENV_POLICY_MAP)


def test_paper_averages_match_the_transcribed_rows():
    # A transcription slip in a row would move its column mean away from the printed average.
    for j, printed in enumerate(mt.PAPER_AVERAGE):
        mean = sum(row[j] for row in mt.PAPER_TABLE1.values()) / len(mt.PAPER_TABLE1)
        assert abs(mean - printed) <= 0.005 + 1e-9, (j, mean, printed)


def test_the_metaworld_recipe_does_not_follow_the_grid_s():
    """Table 1's recipe (docs/metaworld.md, "Recipe") whatever the grid's method files say: 8 samples per task
    per step, lr 1e-3, HPT width 128 with 8 heads, 2000 steps; MoDP the same plus its own section."""
    from modp_bench.metaworld_suite.run import MetaWorldSuite
    from modp_bench.pipeline import RunRequest

    def resolve(method: str):
        return MetaWorldSuite().resolve(RunRequest(method=method))[0]

    for method in ("hpt", "modp"):
        cfg = resolve(method)
        train, model = cfg.train, cfg.model
        assert (train.batch_size, train.batch_per_cell, train.lr, train.steps) == (168, 0, 1e-3, 2000)
        assert (model.d_model, model.n_heads, model.n_blocks) == (128, 8, 4) and cfg.interface is None
        assert cfg.eval.stop_at_success and "interface" not in cfg.to_dict()
    assert resolve("hpt-equal-steps").train.steps == 2000  # on pi_base's 2000


def test_parse_tasks():
    assert mt.parse_tasks("mt21") == list(mt.MT21)
    assert mt.parse_tasks("door-open-v2, hand-insert-v3,door-open") == ["door-open-v3", "hand-insert-v3"]
    assert mt.parse_tasks("pretrain") == list(mt.PRETRAIN) and len(mt.PRETRAIN) == 29
    assert not set(mt.PRETRAIN) & set(mt.MT21)
    assert mt.parse_tasks("pick-place-v2,door-open") == ["pick-place-v3", "door-open-v3"]
    with pytest.raises(BenchError) as exc:
        mt.parse_tasks("door-open-v3,pick-plaice-v3")
    assert exc.value.field == "--tasks" and "pick-plaice-v3" in str(exc.value)


@pytest.mark.metaworld
def test_pretrain_tasks_are_mt50_outside_table1():
    from metaworld.env_dict import MT50_V3

    assert list(mt.PRETRAIN) == [t for t in MT50_V3 if t not in mt.MT21]
    mt.check_installed(mt.PRETRAIN)


def test_obs_split_partitions_the_39_dims():
    from modp_bench.metaworld_suite import env

    both = np.concatenate([env.AGENT_INDEX, env.ENV_INDEX])
    assert sorted(both.tolist()) == list(range(39))
    obs = np.arange(39, dtype=np.float64)[None].repeat(3, 0)
    a, e = env.split_obs(obs)
    assert a.shape == (3, 8) and e.shape == (3, 31) and a.dtype == np.float32
    assert a[0].tolist() == [0, 1, 2, 3, 18, 19, 20, 21]


@pytest.mark.metaworld
def test_episode_is_a_function_of_its_seed():
    from modp_bench.metaworld_suite.env import make_task_env

    def first_obs(seed):
        e = make_task_env("door-open-v3", seed)
        o, _ = e.reset()
        e.close()
        return o

    assert np.array_equal(first_obs(5), first_obs(5))
    assert not np.array_equal(first_obs(5)[36:], first_obs(6)[36:])  # goal differs


def test_bad_task_name_exits_2_and_writes_nothing(tmp_path):
    r = run_cli(
        "collect", "--suite", "metaworld", "--tasks", "door-opem-v3", "--out", str(tmp_path / "d"), cwd=tmp_path
    )
    assert r.returncode == 2 and "--tasks" in r.stderr and "door-opem-v3" in r.stderr
    assert not (tmp_path / "d").exists()


# ---- store ----------------------------------------------------------------------------------------------------


@pytest.mark.metaworld
def test_collect_store_errors(tmp_path):
    from modp_bench.metaworld_suite.collect import collect_task, load_task_rollouts

    d = tmp_path / "demos"
    meta = collect_task("door-open-v3", 1, d)
    assert meta["complete"] and len(meta["episodes"]) == 1
    ep = load_task_rollouts(d, "door-open-v3")[0]
    assert ep["success"] and ep["obs"].shape == (ep["actions"].shape[0] + 1, 39)
    assert ep["seed"] == 0 and np.abs(ep["actions"]).max() <= 1.0

    with pytest.raises(BenchError, match="no demonstrations"):
        load_task_rollouts(d, "hand-insert-v3")
    h5 = d / "door-open-v3.h5"
    data = h5.read_bytes()
    h5.write_bytes(data[: len(data) // 2])
    with pytest.raises(BenchError, match="truncated or not HDF5") as exc:
        load_task_rollouts(d, "door-open-v3")
    assert exc.value.file == str(h5)
    js = d / "door-open-v3.json"
    js.write_text(json.dumps({"format": "something-else"}))
    with pytest.raises(BenchError, match="not a modp-bench MetaWorld demo file"):
        load_task_rollouts(d, "door-open-v3")


# ---- collect -> run -> report through the real CLI -------------------------------------------------------------


def _runs_ok(r: subprocess.CompletedProcess) -> None:
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]


@pytest.mark.metaworld
@pytest.mark.slow
def test_tiny_collect_run_report_on_two_tasks(tmp_path):
    demos, runs, out = tmp_path / "demos", tmp_path / "runs", tmp_path / "report"
    _runs_ok(
        run_cli("collect", "--suite", "metaworld", "--tasks", TWO, "--episodes", "2", "--out", str(demos), cwd=tmp_path)
    )
    for t in TWO.split(","):
        meta = json.loads((demos / f"{t}.json").read_text())
        assert meta["complete"] and len(meta["episodes"]) == 2
        assert all(e["episode_seed"] < 1_000_000 for e in meta["episodes"])
    # A second collect finds everything complete and writes nothing.
    before = {p.name: p.stat().st_mtime_ns for p in demos.iterdir()}
    _runs_ok(
        run_cli("collect", "--suite", "metaworld", "--tasks", TWO, "--episodes", "2", "--out", str(demos), cwd=tmp_path)
    )
    assert before == {p.name: p.stat().st_mtime_ns for p in demos.iterdir()}

    common = ["--suite", "metaworld", "--tasks", TWO, "--demos", str(demos), "--out", str(runs), "--episodes", "1"]
    small = ["--steps", "3", "--set", "train.log_every=1", "--set", "train.val_every=1", "--set", "eval.max_steps=30"]
    # mlp: a registered policy the suite knows nothing special about; hpt-equal-steps: pi_base continued with the
    # HPT loss for MoDP's fine-tuning steps
    for method in ("hpt", "modp", "mlp", "hpt-equal-steps"):
        _runs_ok(run_cli("run", "--method", method, *common, *small, cwd=tmp_path))
        run_dir = runs / "scratch" / method / "seed0"
        m = json.loads((run_dir / "metrics.json").read_text())
        assert m["suite"] == "metaworld" and m["mode"] == "scratch" and m["complete"]
        assert set(m["cells"]) == set(TWO.split(","))
        for c in m["cells"].values():
            assert c["episodes"] == 1 and 0 <= c["successes_once"] <= 1 and 1 <= c["mean_steps"] <= 30
        steps = 3  # --steps 3 sets every method's own steps, modp's and hpt-equal-steps' on their pi_base's 3
        assert m["train_steps"] == steps
        log = (run_dir / "train_log.csv").read_text().splitlines()
        header = log[0].split(",")
        assert "loss" in header and "val_loss" in header and len(log) == 1 + steps
        val = [row.split(",")[header.index("val_loss")] for row in log[1:]]
        assert all(float(v) > 0 for v in val)  # one held-out episode per task
        vrows = (run_dir / "val_action_loss.csv").read_text().splitlines()
        assert vrows[0] == "step,val_action_loss" and [r.split(",")[0] for r in vrows[1:]] == [
            str(s) for s in range(1, steps + 1)
        ]
        if method != "modp":  # the objective is the imitation loss: the two validation columns agree
            assert [float(r.split(",")[1]) for r in vrows[1:]] == pytest.approx([float(v) for v in val], rel=1e-5)
        assert (run_dir / "config.yaml").exists() and (run_dir / "checkpoint.pt").exists()

    # The fingerprint script reads the collection as the runs recorded it (provenance.demos).
    fp = subprocess.run(
        [sys.executable, str(REPO / "scripts" / "demos_fingerprint.py"), str(demos), "--suite", "metaworld"]
        + ["--tasks", TWO],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert fp.returncode == 0, fp.stderr
    recorded = json.loads((runs / "scratch" / "hpt" / "seed0" / "metrics.json").read_text())["provenance"]["demos"]
    assert sorted(recorded) == [f"sawyer:{t}" for t in sorted(TWO.split(","))]
    rows = {line.split(" | ")[0][2:]: line for line in fp.stdout.splitlines() if line.startswith("| sawyer:")}
    for key, value in recorded.items():
        assert rows[key].startswith(f"| {key} | 2 |") and rows[key].endswith(f"| `{value}` |")

    # A different config in the same folder is refused (exit 2), the finished run untouched.
    mtime = (runs / "scratch" / "hpt" / "seed0" / "metrics.json").stat().st_mtime_ns
    r = run_cli("run", "--method", "hpt", *common, "--steps", "4", "--set", "eval.max_steps=30", cwd=tmp_path)
    assert r.returncode == 2 and "different config" in r.stderr
    assert (runs / "scratch" / "hpt" / "seed0" / "metrics.json").stat().st_mtime_ns == mtime

    _runs_ok(run_cli("report", "--suite", "metaworld", "--runs", str(runs), "--out", str(out), cwd=tmp_path))
    md = (out / "leaderboard.md").read_text()
    assert "door-open-v2 → door-open-v3" in md and "HPT scratch — ours" in md and "MoDP scratch — ours" in md
    assert "MLP scratch — ours" in md and "HPT at MoDP's total steps scratch — ours" in md
    assert "HPT at MoDP's total steps scratch saw as many steps in all: compare with it" in md  # on MoDP's line
    assert "MoDP scratch saw as many steps in all: compare with it" in md  # on the control's line
    assert "Generated by" in md  # provenance footer
    data = json.loads((out / "leaderboard.json").read_text())
    cols = {(c["method"], c["mode"]): c for c in data["columns"]}
    hpt = json.loads((runs / "scratch" / "hpt" / "seed0" / "metrics.json").read_text())
    for t in TWO.split(","):
        cell = cols[("hpt", "scratch")]["cells"][t]
        assert cell["successes"] == hpt["cells"][t]["successes_once"] and cell["episodes"] == 1
        assert cell["paper"] == mt.paper_value(t, "hpt", "scratch")
        assert cell["low"] <= cell["rate"] <= cell["high"]
    csv_lines = (out / "leaderboard.csv").read_text().splitlines()  # "# " provenance lines, then the header
    assert [x for x in csv_lines if not x.startswith("# ")][0].startswith("task,paper_task,method,mode")
    for png in ("loss_curves.png", "table1_success.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.metaworld
def test_run_without_demos_names_the_collect_command(tmp_path):
    r = run_cli(
        "run", "--suite", "metaworld", "--method", "hpt", "--tasks", "door-open-v3",
        "--demos", str(tmp_path / "none"), "--out", str(tmp_path / "runs"), cwd=tmp_path,
    )  # fmt: skip
    assert r.returncode == 2 and "modp-bench collect --suite metaworld --tasks door-open-v3" in r.stderr
    assert not (tmp_path / "runs").exists()


def test_report_without_runs_is_an_error(tmp_path):
    r = run_cli(
        "report", "--suite", "metaworld", "--runs", str(tmp_path / "none"), "--out", str(tmp_path / "o"), cwd=tmp_path
    )
    assert r.returncode == 2 and "--runs" in r.stderr
    assert not (tmp_path / "o").exists()


@pytest.mark.metaworld
def test_collect_resumes_after_a_kill(tmp_path):
    from modp_bench.metaworld_suite.collect import collect_cmd, task_paths

    d = tmp_path / "demos"
    collect_cmd("door-open-v3", 1, 1, d)
    done_mtime = task_paths(d, "door-open-v3")[1].stat().st_mtime_ns
    # A kill during the next task leaves a temporary HDF5 and no JSON: that task is redone, the other skipped.
    h5, js = task_paths(d, "hand-insert-v3")
    h5.with_suffix(".h5.tmp").write_bytes(b"partial")
    h5.write_bytes(b"renamed before the JSON was written")
    summaries = collect_cmd("door-open-v3,hand-insert-v3", 1, 1, d)
    assert [s["task"] for s in summaries] == ["hand-insert-v3"]
    assert task_paths(d, "door-open-v3")[1].stat().st_mtime_ns == done_mtime
    assert json.loads(js.read_text())["complete"] and not h5.with_suffix(".h5.tmp").exists()


@pytest.mark.metaworld
@pytest.mark.slow
def test_run_killed_mid_training_resumes_to_the_same_metrics(tmp_path):
    from modp_bench.metaworld_suite.collect import collect_cmd

    demos = tmp_path / "demos"
    collect_cmd(TWO, 2, 1, demos)
    args = ["run", "--suite", "metaworld", "--method", "hpt", "--tasks", TWO, "--demos", str(demos), "--episodes", "1"]
    args += ["--steps", "4", "--set", "train.log_every=1", "--set", "train.ckpt_every=1", "--set", "eval.max_steps=20"]
    _runs_ok(run_cli(*args, "--out", str(tmp_path / "a"), cwd=tmp_path))
    killed = run_cli(*args, "--out", str(tmp_path / "b"), die_at=2, cwd=tmp_path)
    assert killed.returncode != 0 and not (tmp_path / "b" / "scratch" / "hpt" / "seed0" / "metrics.json").exists()
    _runs_ok(run_cli(*args, "--out", str(tmp_path / "b"), cwd=tmp_path))

    def metrics(root):
        return json.loads((root / "scratch" / "hpt" / "seed0" / "metrics.json").read_text())

    assert stable(metrics(tmp_path / "a")) == stable(metrics(tmp_path / "b"))


@pytest.mark.metaworld
@pytest.mark.slow
def test_trunk_pretrained_here_initialises_a_frozen_finetune(tmp_path):
    """The finetune columns' recipe, tiny: HPT on a pretraining task, then HPT and MoDP on a Table-1 task from its
    checkpoint with the trunk frozen; the config names the trunk and the trunk's weights stay the pretrained."""
    import torch

    from modp_bench.checkpoint import load_checkpoint
    from modp_bench.metaworld_suite.collect import collect_cmd
    from modp_bench.pipeline import check_init

    demos = tmp_path / "demos"
    collect_cmd("reach-v3,door-open-v3", 2, 1, demos)
    small = ["--episodes", "1", "--steps", "2", "--set", "eval.max_steps=10", "--demos", str(demos)]
    pre = ["--tasks", "reach-v3", "--out", str(tmp_path / "pre")]  # reach-v3: one of the pretraining tasks
    _runs_ok(run_cli("run", "--suite", "metaworld", "--method", "hpt", *pre, *small, cwd=tmp_path))
    trunk = tmp_path / "pre" / "scratch" / "hpt" / "seed0" / "checkpoint.pt"
    ft = ["--tasks", "door-open-v3", "--init", str(trunk), "--freeze-trunk", "--out", str(tmp_path / "runs")]
    for method in ("hpt", "modp"):
        _runs_ok(run_cli("run", "--suite", "metaworld", "--method", method, *ft, *small, cwd=tmp_path))
        run_dir = tmp_path / "runs" / "finetune" / method / "seed0"
        cfg = yaml.safe_load((run_dir / "config.yaml").read_text())
        assert cfg["init"] == str(trunk) and cfg["freeze_trunk"] is True
        assert cfg["init_digest"] == check_init(trunk)  # the trunk's weights, not just its path
        assert json.loads((run_dir / "metrics.json").read_text())["mode"] == "finetune"
    before = {k: v for k, v in load_checkpoint(trunk)["model"].items() if k.startswith("trunk.")}
    after = load_checkpoint(tmp_path / "runs" / "finetune" / "hpt" / "seed0" / "checkpoint.pt")["model"]
    assert before and all(torch.equal(v, after[k]) for k, v in before.items())
    # another trunk saved at the same path (pretrained again, on another machine): the run is not taken as done
    ckpt = torch.load(trunk, weights_only=True)
    name = next(k for k in ckpt["model"] if k.startswith("trunk."))
    ckpt["model"][name] = ckpt["model"][name] + 1.0
    torch.save(ckpt, trunk)
    r = run_cli("run", "--suite", "metaworld", "--method", "hpt", *ft, *small, cwd=tmp_path)
    assert r.returncode != 0 and "init_digest" in r.stderr, r.stderr[-2000:]


def test_a_method_file_s_metaworld_section_goes_over_the_recipe(tmp_path, monkeypatch):
    from modp_bench.metaworld_suite.run import MetaWorldSuite
    from modp_bench.pipeline import RunRequest
    from modp_bench.runtime import REPO_ROOT

    monkeypatch.setenv("MODP_BASELINES", str(REPO_ROOT / "baselines" / "metaworld"))

    def steps(method: str, **kw) -> int:
        return MetaWorldSuite().resolve(RunRequest(method=method, **kw))[0].train.steps

    assert (steps("hpt-short"), steps("modp-from-short"), steps("hpt-budget"), steps("hpt")) == (500, 3500, 4000, 2000)
    assert steps("hpt-from-short") == 3500  # the paired control of modp-from-short: its steps on the same base
    assert steps("hpt-short", overrides={"train.steps": "7"}) == 7 and steps("hpt-short", steps=9) == 9
    bad = tmp_path / "hpt-bad.yaml"
    bad.write_text("method: hpt-bad\nextends: hpt\nsuites:\n  metaworlds: {train.steps: 5}\n")
    monkeypatch.setenv("MODP_BASELINES", str(tmp_path))
    with pytest.raises(BenchError) as exc:
        steps("hpt-bad")
    assert exc.value.field == "suites.metaworlds" and str(bad) in str(exc.value)
    bad.write_text("method: hpt-bad\nextends: hpt\nsuites:\n  metaworld: {train.stepz: 5}\n")
    with pytest.raises(BenchError) as exc:
        steps("hpt-bad")
    assert "train.stepz" in str(exc.value)
    # steps_of counts the grid's steps: a target (or its base run) with MetaWorld steps of its own is refused
    bad.write_text("method: hpt-bad\nextends: hpt\nsuites:\n  metaworld: {train.steps: 5}\n")
    ctl = tmp_path / "hpt-ctl.yaml"
    ctl.write_text("method: hpt-ctl\nextends: hpt-equal-steps\nsteps_of: hpt-bad\n")
    with pytest.raises(BenchError) as exc:
        steps("hpt-ctl")
    assert exc.value.field == "steps_of" and str(ctl) in str(exc.value) and "'hpt-bad'" in str(exc.value)
    (tmp_path / "modp-on-bad.yaml").write_text("method: modp-on-bad\nextends: modp\nbase_method: hpt-bad\n")
    ctl.write_text("method: hpt-ctl\nextends: hpt-equal-steps\nbase_method: hpt-bad\nsteps_of: modp-on-bad\n")
    with pytest.raises(BenchError) as exc:
        steps("hpt-ctl")
    assert exc.value.field == "steps_of" and "'hpt-bad'" in str(exc.value)


def test_method_files_name_the_suites_there_are():
    from modp_bench.methods import SUITE_SECTIONS
    from modp_bench.suites import SUITES

    assert SUITE_SECTIONS == SUITES


def test_a_policy_that_trains_nothing_is_refused_before_any_work(tmp_path):
    r = run_cli("run", "--suite", "metaworld", "--method", "expert", "--out", str(tmp_path / "runs"), cwd=tmp_path)
    assert r.returncode == 2 and "expert.yaml: policy: MetaWorld runs trained policies only" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and not (tmp_path / "runs").exists()
