"""`modp-bench sweep`: skipping complete runs, running the missing ones in real subprocesses, failures, Ray.

The runs here are a tiny stand-in program (FAKE_RUN) that takes the same command line as ``modp-bench run`` and
writes a valid metrics.json, so no test trains a model; the sweep's subprocess, log, scheduling and Ray
machinery are the real ones.
"""

from __future__ import annotations

import io
import json
import os
import sys
import textwrap
from pathlib import Path

import pytest
from rich.console import Console
from typer.testing import CliRunner

from modp_bench import sweep as sw
from modp_bench.cli import app
from modp_bench.errors import BenchError

FAKE_RUN = textwrap.dedent(
    """
    import argparse, json, os, sys, time
    from pathlib import Path

    argv = sys.argv[1:]
    p = argparse.ArgumentParser()
    p.add_argument("cmd")
    for opt in ("--method", "--group", "--protocol", "--profile", "--out"):
        p.add_argument(opt, required=True)
    p.add_argument("--seed", type=int, required=True)
    p.add_argument("--episodes", type=int, required=True)
    p.add_argument("--set", action="append", default=[])
    p.add_argument("--fail", action="store_true")
    a = p.parse_args(argv)
    start = time.time()
    print(f"fake run {a.method} {a.group} seed {a.seed}", flush=True)
    if a.fail:
        print("simulated training crash", file=sys.stderr)
        sys.exit(3)
    time.sleep(0.3)
    d = Path(a.out) / a.protocol / a.group / a.method / f"seed{a.seed}"
    d.mkdir(parents=True, exist_ok=True)
    k = (a.seed + len(a.method)) % (a.episodes + 1)
    from modp_bench.grid.config import load_grid
    from modp_bench.splits import load_split, split_path
    grid = load_grid()  # the real hashes, as a real run records them (the sweep skips only current runs)
    split = load_split(split_path(Path("splits"), a.protocol, a.group), grid)
    metrics = {
        "suite": "grid", "method": a.method, "group": a.group, "protocol": a.protocol, "seed": a.seed,
        "grid_hash": grid.hash(), "split_hash": split.split_hash(), "profile": a.profile, "train_steps": 1,
        "cells": {"a4:e4": {"episodes": a.episodes, "successes_once": k, "successes_at_end": k,
                            "success_once": k / a.episodes, "success_at_end": k / a.episodes}},
        "timing": {"train_s": 0.0, "eval_s": 0.0, "samples_per_s": 0.0},
        "provenance": {"command": "fake", "commit": "fake", "versions": {}, "machine": {}},
        "fake": {"argv": argv, "start": start, "end": time.time(), "omp": os.environ.get("OMP_NUM_THREADS")},
        "complete": True,
    }
    (d / "metrics.json").write_text(json.dumps(metrics))
    """
)


REGISTERED = ["expert", "hpt", "modp", "modp-no-aepd-loss", "oracle"]


@pytest.fixture(autouse=True)
def registered_methods(monkeypatch):
    """Method validation reads baselines/*.yaml, which other work fills in; pin the registry for these tests."""
    monkeypatch.setattr(sw, "known_methods", lambda: list(REGISTERED))


@pytest.fixture()
def fake(tmp_path: Path) -> Path:
    path = tmp_path / "fake_run.py"
    path.write_text(FAKE_RUN)
    return path


def builder(script: Path, fail: set[tuple[str, int]] = frozenset()):
    """The real `run` arguments, given to the stand-in program instead of `python -m modp_bench`."""

    def build(spec: sw.RunSpec) -> list[str]:
        argv = [sys.executable, str(script), *sw.run_argv(spec)[3:]]
        return argv + (["--fail"] if (spec.method, spec.seed) in fail else [])

    return build


def metrics(out: Path, method: str, seed: int, group: str = "cross-domain") -> dict:
    return json.loads((out / "canonical" / group / method / f"seed{seed}" / "metrics.json").read_text())


def sweep(out: Path, build, **kw) -> tuple[int, str]:
    buf = io.StringIO()
    args = dict(
        protocol="canonical",
        groups="cross-domain",
        methods="hpt,modp",
        seeds="0,1,2",
        workers=2,
        backend="local",
        address=None,
        profile="quick",
        episodes=4,
        out=out,
        overrides={"train.lr": "0.001"},
    )
    args.update(kw)
    code = sw.sweep_cmd(**args, argv_builder=build, console=Console(file=buf, width=250), refresh_s=0.05)
    return code, buf.getvalue()


def test_run_argv_is_the_real_cli():
    spec = sw.RunSpec("canonical", "cross-env", "modp", 2, "quick", 30, Path("results/runs"), (("modp.gamma", "0.1"),))
    assert sw.run_argv(spec) == [
        sys.executable,
        "-m",
        "modp_bench",
        "run",
        "--method",
        "modp",
        "--group",
        "cross-env",
        "--protocol",
        "canonical",
        "--seed",
        "2",
        "--profile",
        "quick",
        "--episodes",
        "30",
        "--out",
        "results/runs",
        "--set",
        "modp.gamma=0.1",
    ]
    assert spec.log_path == Path("results/runs/canonical/cross-env/modp/seed2/run.log")
    # every option it passes is one `modp-bench run` declares
    res = CliRunner().invoke(app, ["run", "--help"])
    for opt in ("--method", "--group", "--protocol", "--seed", "--profile", "--episodes", "--out", "--set"):
        assert opt in res.output


def test_sweep_skips_complete_runs_runs_missing_ones_and_reports_failures(fake: Path, tmp_path: Path):
    out = tmp_path / "runs"
    # hpt seed 0 is complete already: it must be skipped, untouched
    done = out / "canonical" / "cross-domain" / "hpt" / "seed0"
    done.mkdir(parents=True)
    (done / "metrics.json").write_text(json.dumps({"complete": True, "profile": "quick", "marker": "keep me"}))
    # modp seed 0 was killed earlier: metrics says incomplete, so it runs again
    killed = out / "canonical" / "cross-domain" / "modp" / "seed0"
    killed.mkdir(parents=True)
    (killed / "metrics.json").write_text(json.dumps({"complete": False}))

    code, text = sweep(out, builder(fake, fail={("hpt", 1)}))
    assert code == 1
    assert json.loads((done / "metrics.json").read_text())["marker"] == "keep me"
    assert not (done / "run.log").exists()
    for method, seed in (("modp", 0), ("hpt", 2), ("modp", 2)):
        m = metrics(out, method, seed)
        assert m["complete"] is True
        spec = sw.RunSpec("canonical", "cross-domain", method, seed, "quick", 4, out, (("train.lr", "0.001"),))
        assert m["fake"]["argv"] == sw.run_argv(spec)[3:]  # the real run arguments reached the process
        expected_threads = os.environ.get("MODP_THREADS") or str(max(1, (os.cpu_count() or 1) // 2))
        assert m["fake"]["omp"] == expected_threads
        log = (out / "canonical" / "cross-domain" / method / f"seed{seed}" / "run.log").read_text()
        assert f"fake run {method} cross-domain seed {seed}" in log and "=== exit status 0" in log
    # modp waits for the hpt run of its (group, seed), even with a free worker
    assert metrics(out, "modp", 2)["fake"]["start"] >= metrics(out, "hpt", 2)["fake"]["end"]
    # the failed run: its log holds stderr; the modp run depending on it is not started; others went on
    hpt1 = out / "canonical" / "cross-domain" / "hpt" / "seed1"
    assert "simulated training crash" in (hpt1 / "run.log").read_text()
    assert not (hpt1 / "metrics.json").exists()
    assert not (out / "canonical" / "cross-domain" / "modp" / "seed1").exists()
    assert f"failed: cross-domain/hpt/seed1 — exit status 3 — log: {hpt1 / 'run.log'}" in text
    assert "failed: cross-domain/modp/seed1 — not started: cross-domain/hpt/seed1 failed" in text
    rec = json.loads((out / "canonical" / "sweeps.jsonl").read_text().splitlines()[-1])
    status = {(j["method"], j["seed"]): j["status"] for j in rec["jobs"]}
    assert status == {
        ("hpt", 0): "skipped",
        ("modp", 0): "done",
        ("hpt", 1): "failed",
        ("modp", 1): "blocked",
        ("hpt", 2): "done",
        ("modp", 2): "done",
    }
    assert rec["wall_s"] > 0 and rec["backend"] == "local" and rec["workers"] == 2

    # rerun without the crash: only the two missing runs execute; the log of hpt seed 1 keeps both attempts
    code, text = sweep(out, builder(fake))
    assert code == 0
    rec = json.loads((out / "canonical" / "sweeps.jsonl").read_text().splitlines()[-1])
    ran = sorted((j["method"], j["seed"]) for j in rec["jobs"] if j["status"] == "done")
    assert ran == [("hpt", 1), ("modp", 1)]
    assert (hpt1 / "run.log").read_text().count("=== modp-bench sweep on") == 2
    # nothing left: a third sweep runs nothing and writes no record
    lines = (out / "canonical" / "sweeps.jsonl").read_text().splitlines()
    code, text = sweep(out, builder(fake))
    assert code == 0 and "nothing to do" in text
    assert (out / "canonical" / "sweeps.jsonl").read_text().splitlines() == lines


def test_zero_exit_without_metrics_is_a_failure(tmp_path: Path):
    out = tmp_path / "runs"

    def build(spec: sw.RunSpec) -> list[str]:
        return [sys.executable, "-c", "print('forgot to write metrics')"]

    code, text = sweep(out, build, methods="hpt", seeds="0", workers=1)
    assert code == 1 and "is not complete" in text


def test_bad_input(tmp_path: Path, monkeypatch):
    out = tmp_path / "runs"
    cases = [
        ({"groups": "cross-nothing"}, "--groups"),
        ({"seeds": "a"}, "--seeds"),
        ({"seeds": "3-1"}, "--seeds"),
        ({"workers": 0}, "--workers"),
        ({"backend": "slurm"}, "--backend"),
        ({"address": "ray://x:1"}, "--address"),
        ({"methods": " , "}, "--methods"),
        ({"protocol": "bogus"}, "--protocol"),
        ({"profile": "huge"}, "--profile"),
        ({"overrides": {"train.nosuchkey": "1"}}, "--set train.nosuchkey"),
        ({"overrides": {"train.steps": "many"}}, "--set train.steps"),
        ({"overrides": {"train.steps": "0"}}, "train.steps"),
        ({"overrides": {"model.n_heads": "3"}}, "model.d_model"),
    ]
    for kw, field in cases:
        with pytest.raises(BenchError) as err:
            sweep(out, builder(tmp_path / "none.py"), **kw)
        assert err.value.field == field, (kw, err.value)
        assert not out.exists(), kw  # validated before the first run folder
    with pytest.raises(BenchError, match="unknown method 'nosuchmethod'") as err:
        sweep(out, builder(tmp_path / "none.py"), methods="hpt,nosuchmethod")
    assert err.value.field == "--methods"
    # Ray missing: a clear message naming the extra (sys.modules[name] = None makes the import fail)
    monkeypatch.setitem(sys.modules, "ray", None)
    with pytest.raises(BenchError, match=r"pip install modp-bench\[ray\]"):
        sweep(out, builder(tmp_path / "none.py"), backend="ray", methods="hpt", seeds="0")
    assert not out.exists()
    # through the CLI: exit status 2 and one line
    res = CliRunner().invoke(app, ["sweep", "--workers", "0", "--out", str(out)])
    assert res.exit_code == 2 and "--workers: must be at least 1" in res.output


def test_cli_sweep_with_everything_complete(tmp_path: Path):
    out = tmp_path / "runs"
    for m in ("hpt", "modp"):
        d = out / "canonical" / "in-domain" / m / "seed0"
        d.mkdir(parents=True)
        (d / "metrics.json").write_text(json.dumps({"complete": True}))
    res = CliRunner().invoke(
        app, ["sweep", "--groups", "in-domain", "--seeds", "0", "--out", str(out), "--methods", "hpt,modp"]
    )
    assert res.exit_code == 0, res.output
    assert "nothing to do" in res.output


@pytest.mark.slow
def test_ray_backend_on_a_local_cluster(fake: Path, tmp_path: Path):
    ray = pytest.importorskip("ray", reason="ray is not installed (pip install modp-bench[ray])")
    out = tmp_path / "runs"
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        code, text = sweep(
            out, builder(fake, fail={("modp", 1)}), backend="ray", methods="hpt,modp", seeds="0,1", workers=2
        )
    finally:
        ray.shutdown()
    assert code == 1
    for method, seed in (("hpt", 0), ("modp", 0), ("hpt", 1)):
        m = metrics(out, method, seed)
        assert m["complete"] is True and m["fake"]["omp"] == "1"
    assert metrics(out, "modp", 0)["fake"]["start"] >= metrics(out, "hpt", 0)["fake"]["end"]
    log = out / "canonical" / "cross-domain" / "modp" / "seed1" / "run.log"
    assert "simulated training crash" in log.read_text()
    assert f"failed: cross-domain/modp/seed1 — exit status 3 — log: {log}" in text
    rec = json.loads((out / "canonical" / "sweeps.jsonl").read_text().splitlines()[-1])
    assert rec["backend"] == "ray" and all(j["host"] for j in rec["jobs"])


def test_ray_backend_without_a_cluster(tmp_path: Path, monkeypatch):
    ray = pytest.importorskip("ray", reason="ray is not installed (pip install modp-bench[ray])")
    if ray.is_initialized():
        pytest.skip("a Ray session is already open in this process")
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    with pytest.raises(BenchError, match="cannot connect to a Ray cluster at 'auto'") as err:
        sweep(tmp_path / "runs", builder(tmp_path / "none.py"), backend="ray", methods="hpt", seeds="0")
    assert err.value.field == "--address"


def test_plan_never_skips_a_complete_run_of_another_grid(tmp_path: Path, monkeypatch):
    from modp_bench.runtime import REPO_ROOT

    monkeypatch.chdir(REPO_ROOT)  # the split files the runs would use
    out = tmp_path / "runs"
    stale = out / "canonical" / "cross-domain" / "hpt" / "seed0"
    stale.mkdir(parents=True)
    (stale / "metrics.json").write_text(json.dumps({"complete": True, "profile": "quick", "grid_hash": "0" * 12}))
    jobs = sw.plan("canonical", ["cross-domain"], ["hpt"], [0, 1], "quick", 30, out, {}, sw.run_argv)
    assert (
        jobs[0].status == "failed" and f"grid hash {'0' * 12} != " in jobs[0].message and str(stale) in jobs[0].message
    )
    assert jobs[1].status == "queued"


def test_plan_loads_the_grid_and_split_once_per_group(tmp_path: Path, monkeypatch):
    from modp_bench.runtime import REPO_ROOT

    monkeypatch.chdir(REPO_ROOT)
    out = tmp_path / "runs"
    for seed in (0, 1, 2):
        d = out / "canonical" / "cross-domain" / "hpt" / f"seed{seed}"
        d.mkdir(parents=True)
        (d / "metrics.json").write_text(json.dumps({"complete": True, "profile": "quick", "split_hash": "f" * 12}))
    calls = []
    real = sw.current_hashes
    monkeypatch.setattr(sw, "current_hashes", lambda *a, **k: calls.append(a) or real(*a, **k))
    jobs = sw.plan("canonical", ["cross-domain"], ["hpt"], [0, 1, 2], "quick", 30, out, {}, sw.run_argv)
    assert [j.status for j in jobs] == ["failed"] * 3 and all("split hash ffffffffffff != " in j.message for j in jobs)
    assert len(calls) == 1


def test_sigterm_stops_the_sweep_its_runs_and_writes_the_record(tmp_path: Path):
    # `kill <sweep>` must behave as Ctrl-C: runs terminated, record written, exit status 130
    import os
    import signal
    import subprocess
    import time

    pids = tmp_path / "pids"
    pids.mkdir()
    sleeper = tmp_path / "sleeper.py"
    sleeper.write_text(
        f"import os, sys, time\nopen(os.path.join({str(pids)!r}, str(os.getpid())), 'w').close()\ntime.sleep(120)\n"
    )
    out = tmp_path / "runs"
    driver = tmp_path / "driver.py"
    driver.write_text(
        "import sys\nfrom pathlib import Path\nfrom modp_bench import sweep as sw\n"
        f"build = lambda spec: [sys.executable, {str(sleeper)!r}]\n"
        "sys.exit(sw.sweep_cmd('canonical', 'cross-domain', 'hpt', '0,1', 2, 'local', None, 'quick', 4,\n"
        f"    Path({str(out)!r}), {{}}, argv_builder=build, refresh_s=0.05))\n"
    )
    from modp_bench.runtime import REPO_ROOT

    proc = subprocess.Popen([sys.executable, str(driver)], cwd=REPO_ROOT, stdout=subprocess.DEVNULL)
    deadline = time.time() + 60
    while len(list(pids.iterdir())) < 2 and time.time() < deadline:
        time.sleep(0.1)
    children = [int(p.name) for p in pids.iterdir()]
    assert len(children) == 2, "the two runs never started"
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=60) == 130
    for pid in children:  # terminated, not left running
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)
    record = json.loads((out / "canonical" / "sweeps.jsonl").read_text().splitlines()[-1])
    assert record["interrupted"] is True


def test_plan_has_the_oracle_of_later_groups_wait_for_the_first_one_s_training(tmp_path: Path, monkeypatch):
    """The oracle trains on train + test cells, the whole grid in every canonical group: one training per seed,
    the other groups' runs wait for it and reuse it; hpt (its own training cells per group) waits for nothing."""
    from modp_bench.runtime import REPO_ROOT

    monkeypatch.chdir(REPO_ROOT)
    groups = ["in-domain", "cross-agent", "cross-env", "cross-domain"]
    jobs = sw.plan("canonical", groups, ["hpt", "oracle"], [0, 1], "quick", 30, tmp_path, {}, sw.run_argv)
    deps = {(j.spec.method, j.spec.group, j.spec.seed): j.depends_on for j in jobs}
    for seed in (0, 1):
        first = deps[("oracle", "in-domain", seed)]
        assert first is None
        for g in groups[1:]:
            dep = deps[("oracle", g, seed)]
            assert dep is not None and (dep.spec.group, dep.spec.seed) == ("in-domain", seed)
            assert deps[("hpt", g, seed)] is None


def test_plan_adds_the_base_run_that_two_listed_methods_build_on(tmp_path: Path, monkeypatch):
    """modp and an ablation both build on hpt: without hpt listed, the sweep runs it first and both wait for it
    (two runs starting the same base run would race for its folder)."""
    from modp_bench.runtime import REPO_ROOT

    monkeypatch.chdir(REPO_ROOT)
    methods = ["modp", "modp-no-aepd-loss"]
    jobs = sw.plan("canonical", ["cross-agent"], methods, [0], "quick", 30, tmp_path, {}, sw.run_argv)
    assert [j.spec.method for j in jobs] == ["hpt", "modp", "modp-no-aepd-loss"]
    assert all(j.depends_on is jobs[0] for j in jobs[1:])
    assert sw.with_base_methods(["hpt", "modp"]) == ["hpt", "modp"]
