"""``modp-bench bench routing``: loading a MoDP run folder, the two routings, bad input, and a
tiny real run through the CLI (2x2 sub-grid, as tests/test_modp.py's end-to-end test)."""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

import pytest
import torch
import yaml
from helpers import collect_tiny, run_args, run_cli
from test_modp import E2E_TINY, SMALL, TINY, dataset, modp, obs, random_masks
from typer.testing import CliRunner

from modp_bench.bench.routing import JSON, MD, PARTIAL, load_modp_run, routing, verdict
from modp_bench.cli import app
from modp_bench.train import CHECKPOINT, CHECKPOINT_FORMAT


def _fake_run(tmp_path: Path, **cfg_over) -> tuple[Path, torch.nn.Module]:
    """A run folder holding a tiny (non-grid-sized) MoDP checkpoint in the training loop's format."""
    policy = modp(route_topk=2)
    random_masks(policy)  # pairs differ, so top-2 and exact differ
    run = tmp_path / "runs" / "canonical" / "cross-domain" / "modp" / "seed0"
    run.mkdir(parents=True)
    cfg = {
        "method": "modp",
        "policy": "modp",
        "suite": "grid",
        "protocol": "canonical",
        "group": "cross-domain",
        "seed": 0,
        "modp": {**SMALL, "route_topk": 2},
        "train": {"steps": 4},
        "eval": {"episodes": 30, "stop_at_success": False, "parallel_envs": 10},
        "eval_cells": ["a2:e2"],
        "grid": {"name": "tiny", "hash": "000000000000"},
        **cfg_over,
    }
    (run / "config.yaml").write_text(yaml.safe_dump(cfg))
    (run / "metrics.json").write_text(json.dumps({"complete": True, "provenance": {"commit": "abc"}}))
    base = policy.base
    extra = {"model": asdict(TINY), "dims": [base.agent_dims, base.env_dims, base.action_dims], "policy": "modp"}
    ckpt = {"format": CHECKPOINT_FORMAT, "step": 4, "model": policy.state_dict(), "extra": extra,
            "normalizers": dataset().normalizers.state_dict()}  # fmt: skip
    torch.save(ckpt, run / CHECKPOINT)
    return run, policy


def test_loaded_run_is_the_saved_model_and_topk_all_pairs_equals_exact(tmp_path) -> None:
    run, saved = _fake_run(tmp_path)
    loaded = load_modp_run(run)
    policy = loaded["policy"]
    assert loaded["modp"].route_topk == 2 and len(loaded["checkpoint_sha256"]) == 64
    state = policy.state_dict()
    assert state.keys() == saved.state_dict().keys()
    assert all(torch.equal(state[k], v) for k, v in saved.state_dict().items())
    a, e = obs("a2", "e2", n=6)
    with torch.no_grad():
        with routing(policy, 0) as p:
            exact = p(a, e, "a2", "e2")
        with routing(policy, policy.cfg.num_pairs) as p:
            full = p(a, e, "a2", "e2")
        with routing(policy, 2) as p:
            top2 = p(a, e, "a2", "e2")
        trained = policy(a, e, "a2", "e2")
    assert torch.allclose(exact, full, atol=1e-6)  # top-P is the exact mixture: the same model
    assert not torch.allclose(exact, top2, atol=1e-4)  # and top-2 is a real approximation of it
    assert torch.equal(trained, top2) and policy.cfg.route_topk == 2  # the context restores the trained routing
    assert all(torch.equal(policy.state_dict()[k], v) for k, v in state.items())  # no mode changed a weight


def test_verdict_rule() -> None:
    v = verdict((10, 120), (12, 120))
    assert v["pass"] and v["topk_rate_in_exact_interval"] and v["exact_rate_in_topk_interval"]
    assert v["exact"]["wilson95"][0] < 10 / 120 < v["exact"]["wilson95"][1] and not v["degenerate"]
    assert not verdict((10, 120), (40, 120))["pass"]
    assert verdict((0, 120), (0, 120))["degenerate"] and verdict((0, 120), (0, 120))["pass"]


def _bench(args: list[str]):
    return CliRunner().invoke(app, ["bench", "routing", *args])


@pytest.mark.parametrize(
    ("edit", "field"),
    [
        (lambda run: None, "grid.hash"),  # loads, then the grid is not the run's
        (lambda run: (run / "config.yaml").unlink(), "config.yaml: --run"),
        (lambda run: _set(run, policy="hpt"), "config.yaml: policy"),
        (lambda run: _set(run, modp={**SMALL, "route_topk": 0}), "config.yaml: modp.route_topk"),
        (lambda run: _set(run, modp={**SMALL, "policy_prototypes": False}), "modp.policy_prototypes"),
        (lambda run: (run / "metrics.json").unlink(), "metrics.json"),
        (lambda run: (run / "metrics.json").write_text('{"complete": false}'), "metrics.json: complete"),
        (lambda run: (run / CHECKPOINT).write_bytes(b"not a checkpoint"), "checkpoint.pt"),
        (lambda run: _ckpt(run, extra={"policy": "hpt"}), "checkpoint.pt: extra.policy"),
        (lambda run: _ckpt(run, step=2), "checkpoint.pt: step"),
    ],
)
def test_bad_run_folders_are_one_line_errors_and_write_nothing(tmp_path, edit, field) -> None:
    run, _ = _fake_run(tmp_path)
    edit(run)
    out = tmp_path / "out"
    out.mkdir()
    (out / MD).write_text("old")
    r = _bench(["--run", str(run), "--out", str(out), "--episodes", "1"])
    assert r.exit_code == 2, r.output
    assert field in r.output and len(r.output.strip().splitlines()) == 1
    assert (out / MD).read_text() == "old" and sorted(p.name for p in out.iterdir()) == [MD]


def test_missing_run_option_and_folder(tmp_path) -> None:
    r = _bench(["--out", str(tmp_path / "out")])
    assert r.exit_code == 2 and "--run" in r.output
    r = _bench(["--run", str(tmp_path / "nope"), "--out", str(tmp_path / "out")])
    assert r.exit_code == 2 and "nope: --run: run folder not found" in r.output
    run, _ = _fake_run(tmp_path)
    r = _bench(["--run", str(run), "--episodes", "0", "--out", str(tmp_path / "out")])
    assert r.exit_code == 2 and "--episodes" in r.output
    assert not (tmp_path / "out").exists()


def _set(run: Path, **over) -> None:
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    (run / "config.yaml").write_text(yaml.safe_dump({**cfg, **over}))


def _ckpt(run: Path, **over) -> None:
    ckpt = torch.load(run / CHECKPOINT, weights_only=True)
    torch.save({**ckpt, **over}, run / CHECKPOINT)


# -- a tiny real run through the CLI (simulator) ------------------------------------------------------------------
@pytest.mark.sim
@pytest.mark.slow
def test_tiny_routing_bench_end_to_end(tiny, tmp_path) -> None:
    """collect -> run --method modp (tiny) -> bench routing --episodes 1: both routings evaluated, files written."""
    grid, runs, out = tiny["grid"], tiny["out"], tmp_path / "out"
    collect_tiny(tiny, "a4:e4,a4:e5,a5:e4")
    r = run_cli(*run_args(tiny, "modp"), *E2E_TINY)
    assert r.returncode == 0, r.stderr[-3000:]
    run = runs / "canonical" / "cross-domain" / "modp" / "seed0"
    before = {p.name: p.stat().st_mtime_ns for p in run.iterdir()}

    r = run_cli("bench", "routing", "--run", str(run), "--episodes", "1", "--out", str(out), "--grid", str(grid))
    assert r.returncode == 0, r.stderr[-3000:]
    assert {p.name: p.stat().st_mtime_ns for p in run.iterdir()} == before  # the run folder is only read
    assert not (out / PARTIAL).exists()
    res = json.loads((out / JSON).read_text())
    metrics = json.loads((run / "metrics.json").read_text())
    assert res["cells"] == ["a5:e5"] and res["episodes"] == 1 and res["run"]["route_topk"] == 2
    assert res["run"]["num_pairs"] == 4 and res["run"]["commit"] == metrics["provenance"]["commit"]
    assert res["parallel_envs"] == 10 and res["stop_at_success"] is False  # the run's own eval settings
    for mode, k in (("topk", 2), ("exact", 0)):
        m = res["modes"][mode]
        c = m["cells"]["a5:e5"]
        assert m["route_topk"] == k and c["episodes"] == 1 and m["avg"]["episodes"] == 1 and m["eval_s"] > 0
        lo, hi = c["success_once_wilson95"]
        assert 0 <= lo <= c["success_once"] <= hi <= 1
        assert c["route_mass"]["inputs"] == c["env_steps"]  # every policy input of the episode
        assert 0 < c["route_mass"]["min"] <= c["route_mass"]["mean"] <= 1
    gap = res["modes"]["topk"]["cells"]["a5:e5"]["action_gap"]
    assert gap["mean_abs"] >= 0 and gap["mean_abs_exact_action"] > 0
    v = res["verdict"]
    assert v["pass"] == (v["topk_rate_in_exact_interval"] and v["exact_rate_in_topk_interval"])
    md = (out / MD).read_text()
    assert str(run) in md and metrics["provenance"]["commit"] in md and "## Verdict" in md and "Rule:" in md
    assert ("**PASS**" in md) == v["pass"] and "bench routing --run" in md.split("Generated by")[1]

    # resumable: with every (mode, cell) in the partial file, a rerun evaluates nothing and gives the same result
    key = {
        "run": str(run.resolve()),
        "checkpoint_sha256": res["run"]["checkpoint_sha256"],
        "episodes": 1,
        "stop_at_success": False,
        "parallel_envs": 10,
        "grid_hash": res["grid"]["hash"],
        "route_topk": 2,
    }
    strip = ("success_once_wilson95", "success_at_end_wilson95")
    modes = {m: {ck: {k: x for k, x in c.items() if k not in strip} for ck, c in res["modes"][m]["cells"].items()}
             for m in ("topk", "exact")}  # fmt: skip
    (out / PARTIAL).write_text(json.dumps({"key": key, "modes": modes}))
    r = run_cli("bench", "routing", "--run", str(run), "--episodes", "1", "--out", str(out), "--grid", str(grid))
    assert r.returncode == 0 and "resuming: 2" in r.stdout and "a5:e5: top-2 routing" not in r.stdout, r.stderr[-2000:]
    again = json.loads((out / JSON).read_text())
    assert again["modes"] == res["modes"] and again["verdict"] == res["verdict"]

    # the packaged 5x5 grid is not the run's grid
    r = run_cli("bench", "routing", "--run", str(run), "--episodes", "1", "--out", str(out))
    assert r.returncode == 2 and "grid.hash" in r.stderr
