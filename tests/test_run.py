"""``modp-bench run`` through the real CLI: bad inputs (exit 2, one line, nothing written), the method
registry and overrides, and (sim) a tiny end-to-end run on a 2x2 sub-grid with demonstrations collected in the
test, its resumption after a SIGKILL, and the expert through the same harness."""

from __future__ import annotations

import json
import shutil
import signal
from pathlib import Path

import pytest
import torch
import yaml
from helpers import TINY_TRAIN, collect_tiny, run_args, run_cli, stable
from typer.testing import CliRunner

from modp_bench.cli import app
from modp_bench.errors import BenchError
from modp_bench.grid.config import load_grid
from modp_bench.methods import check_config, resolve_method

TINY = [*TINY_TRAIN, "--set", "eval.parallel_envs=2"]  # the tiny run, two episodes stepped in lockstep


def _invoke(args: list[str]):
    return CliRunner().invoke(app, args)


# -- bad inputs (no simulator) ----------------------------------------------------------------------------------
def test_unknown_method_lists_known_methods(tiny) -> None:
    r = _invoke([*run_args(tiny, "nope")])
    assert r.exit_code == 2
    assert "unknown method 'nope'" in r.output and "hpt" in r.output and "oracle" in r.output
    assert not tiny["out"].exists()


def test_unknown_group_exits_2(tiny) -> None:
    args = run_args(tiny)
    args[args.index("--group") + 1] = "sideways"
    r = _invoke(args)
    assert r.exit_code == 2 and "unknown group 'sideways'" in r.output


def test_missing_demos_name_the_collect_command_and_write_nothing(tiny) -> None:
    r = _invoke([*run_args(tiny), *TINY])
    assert r.exit_code == 2
    assert f"modp-bench collect --cells a4:e4,a4:e5,a5:e4 --out {tiny['demos']}" in " ".join(r.output.split())
    assert not tiny["out"].exists()


def test_bad_overrides_exit_2(tiny) -> None:
    for bad, msg in [
        (["--set", "train.stepz=3"], "unknown config key 'train.stepz'"),
        (["--set", "train.lr=fast"], "expected float"),
        (["--set", "eval.cells=a4:e4"], "not held out by this split"),
        (["--profile", "turbo"], "unknown profile 'turbo'"),
        (["--device", "tpu"], "unknown device"),
    ]:
        r = _invoke([*run_args(tiny), *bad])
        assert r.exit_code == 2, bad
        assert msg in " ".join(r.output.split()), (bad, r.output)


def test_method_resolution_profiles_and_overrides() -> None:
    quick, path = resolve_method("hpt", "quick", steps=7, overrides={"model.d_model": "64", "train.lr": "1e-4"})
    assert path.name == "hpt.yaml" and quick["train"]["steps"] == 7
    assert quick["model"]["d_model"] == 64 and quick["train"]["lr"] == pytest.approx(1e-4)
    paper, _ = resolve_method("hpt", "paper")
    assert paper["train"]["steps"] == 20000 and paper["train"]["batch_size"] == 1024
    assert paper["train"]["lr"] == pytest.approx(1e-5)
    assert (paper["model"]["d_model"], paper["model"]["n_blocks"], paper["model"]["n_heads"]) == (128, 16, 8)
    small, _ = resolve_method("hpt", "quick", overrides={"model_size": "small"})
    assert small["model"]["n_blocks"] == 16
    oracle, _ = resolve_method("oracle", "quick")
    hpt, _ = resolve_method("hpt", "quick")
    assert oracle["policy"] == "hpt" and oracle["train_on_test"] is True and oracle["model"] == hpt["model"]
    assert oracle["train"] == hpt["train"] and hpt["train_on_test"] is False
    expert, _ = resolve_method("expert", "quick")
    assert expert["policy"] == "expert" and "model" not in expert
    with pytest.raises(BenchError, match="unknown model size"):
        resolve_method("hpt", "quick", overrides={"model_size": "huge"})


def test_episodes_option_overrides_the_method_file_only_when_given(tmp_path: Path, monkeypatch) -> None:
    """`run` without --episodes evaluates eval.episodes of the method file; with it, the option wins."""
    import modp_bench.run as run_mod

    seen = []

    def spy(method, profile, steps, episodes, overrides):
        seen.append(resolve_method(method, profile, steps, episodes, overrides)[0]["eval"]["episodes"])
        raise BenchError("stop here", None, "spy")

    monkeypatch.setattr(run_mod, "resolve_method", spy)
    for extra in ([], ["--episodes", "3"], ["--set", "eval.episodes=5"]):
        r = CliRunner().invoke(app, ["run", "--method", "hpt", "--out", str(tmp_path), *extra])
        assert r.exit_code == 2 and "stop here" in r.output, r.output
    assert seen == [30, 3, 5]


def test_modp_fine_tunes_its_chosen_length_on_top_of_its_base_unless_steps_is_given() -> None:
    """Quick profile: pi_base trains 2500 steps, MoDP (and every ablation) 2500 on top; --steps sets both."""
    assert resolve_method("hpt", "quick")[0]["train"]["steps"] == 2500
    for method in ("modp", "modp-no-aepd-loss", "modp-no-policy-prototypes", "modp-no-agent-env-prototypes"):
        assert resolve_method(method, "quick")[0]["train"]["steps"] == 2500, method
        assert resolve_method(method, "quick", steps=9)[0]["train"]["steps"] == 9, method


def test_the_equal_compute_row_trains_modp_s_total_steps_under_any_options(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """hpt-equal-steps (base_method: hpt, steps_of: modp) continues pi_base for modp's fine-tuning steps, whatever
    sets them; the same control from scratch gets modp's fine-tuning steps + its pi_base's."""
    for args in (("quick",), ("paper",), ("quick", 9)):
        cfg = resolve_method("hpt-equal-steps", *args)[0]
        want = resolve_method("modp", *args)[0]["train"]["steps"]
        assert cfg["train"]["steps"] == want and cfg["base_method"] == "hpt" and cfg["policy"] == "hpt", args
        assert "steps_of" not in cfg, args
    assert resolve_method("hpt-equal-steps", "quick")[0]["train"]["steps"] == 2500
    assert resolve_method("hpt-equal-steps", "quick", overrides={"train.steps": "5"})[0]["train"]["steps"] == 5
    monkeypatch.setenv("MODP_BASELINES", str(tmp_path))
    (tmp_path / "hpt-scratch.yaml").write_text("method: hpt-scratch\nextends: hpt\nsteps_of: modp\n")
    total = {
        args: sum(resolve_method(m, *args)[0]["train"]["steps"] for m in ("hpt", "modp"))
        for args in (("quick",), ("paper",), ("quick", 9))
    }
    assert total[("quick",)] == 5000 and total[("quick", 9)] == 18
    for args, want in total.items():
        assert resolve_method("hpt-scratch", *args)[0]["train"]["steps"] == want, args
    assert resolve_method("hpt-scratch", "quick", overrides={"train.steps": "5"})[0]["train"]["steps"] == 10
    (tmp_path / "hpt-long.yaml").write_text(
        "method: hpt-long\nextends: hpt\nbase_method: hpt-equal-steps\nsteps_of: modp\n"
    )
    with pytest.raises(BenchError, match="no more steps") as exc:
        resolve_method("hpt-long", "quick")
    assert exc.value.field == "steps_of"


def test_a_policy_other_than_modp_continues_its_base_run_s_weights() -> None:
    """build_policy on a base: the same weights (hpt-equal-steps starts where MoDP starts); a base of another
    model is refused in one line."""
    from rich.console import Console

    from modp_bench.pipeline import build_policy
    from modp_bench.policies import build_policy_model

    dims = ({"a1": 5, "a2": 3}, {"e1": 4}, {"a1": 2, "a2": 2})
    model = {
        "d_model": 16,
        "n_blocks": 1,
        "n_heads": 2,
        "n_latents": 2,
        "n_input_tokens": 2,
        "stem_hidden": 8,
        "head_hidden": 8,
        "horizon": 2,
    }
    base = build_policy_model("hpt", model, dims, None)

    def config(model: dict):
        raw, path = resolve_method("hpt-equal-steps", "quick")
        return check_config({**raw, "model": model}, path).with_run(seed=3)

    cfg = config(model)
    policy = build_policy(cfg, dims, base, Path("baselines/hpt-equal-steps.yaml"), Console())
    assert all(torch.equal(v, base.state_dict()[k]) for k, v in policy.state_dict().items())
    fresh = build_policy(cfg, dims, None, Path("baselines/hpt.yaml"), Console()).state_dict()
    assert not all(torch.equal(v, base.state_dict()[k]) for k, v in fresh.items())
    wider = config({**model, "d_model": 32})
    with pytest.raises(BenchError, match="do not fit") as exc:
        build_policy(wider, dims, base, Path("baselines/hpt-equal-steps.yaml"), Console())
    assert exc.value.field == "base_method" and "\n" not in str(exc.value)


def test_a_continuation_of_a_base_with_another_model_is_refused_before_anything_trains(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("MODP_BASELINES", str(tmp_path))
    (tmp_path / "hpt-wide.yaml").write_text("method: hpt-wide\nextends: hpt\nbase_method: hpt\nmodel: {d_model: 128}\n")
    cfg, path = resolve_method("hpt-wide", "quick")
    with pytest.raises(BenchError, match="same policy and model") as exc:
        check_config(cfg, path)
    assert exc.value.field == "base_method"


# -- the run folder and the resumable evaluation file (no simulator) ----------------------------------------------
def test_run_folder_config_check_and_completion(tmp_path: Path) -> None:
    from modp_bench.run_folder import check_saved_config, complete_metrics, write_config, write_metrics

    cfg = {"method": "hpt", "train": {"steps": 6, "lr": 1e-3}, "demos": "data/demos", "device": "cpu"}
    check_saved_config(tmp_path, cfg)  # an empty folder accepts any config
    write_config(tmp_path, cfg, Path("baselines/hpt.yaml"))
    assert yaml.safe_load((tmp_path / "config.yaml").read_text()) == cfg
    check_saved_config(tmp_path, {**cfg, "demos": "elsewhere", "device": "cuda"})  # locations do not count
    check_saved_config(tmp_path, {**cfg, "train": {"steps": 7}})  # a config that never trained: no block
    (tmp_path / "train_log.csv").write_text("step,loss\n")
    with pytest.raises(BenchError, match="different config") as exc:
        check_saved_config(tmp_path, {**cfg, "train": {"steps": 7, "lr": 1e-3}})
    assert exc.value.field == "train.steps" and exc.value.file == str(tmp_path / "config.yaml")
    with pytest.raises(BenchError) as exc:  # a key on one side only
        check_saved_config(tmp_path, {**cfg, "train": {"steps": 6}})
    assert exc.value.field == "train.lr"

    assert complete_metrics(tmp_path) is None
    write_metrics(tmp_path, {"complete": False})
    assert complete_metrics(tmp_path) is None
    (tmp_path / "metrics.json").write_text('{"complete": tr')
    assert complete_metrics(tmp_path) is None
    assert write_metrics(tmp_path, {"complete": True, "cells": {}}) == tmp_path / "metrics.json"
    assert complete_metrics(tmp_path) == {"complete": True, "cells": {}}
    assert not (tmp_path / "metrics.json.tmp").exists()


def test_partial_evaluation_resumes_only_with_the_same_settings(tmp_path: Path) -> None:
    from modp_bench.evaluate import load_partial, save_partial

    path = tmp_path / "eval_cells.json"
    settings = {"episodes": 2, "stop_at_success": False, "parallel_envs": 2}
    assert load_partial(path, settings) == {}
    cells = {"a5:e5": {"episodes": 2, "successes_once": 1}}
    save_partial(path, settings, cells)
    assert json.loads(path.read_text()) == {**settings, "cells": cells}
    assert load_partial(path, settings) == cells
    assert load_partial(path, {**settings, "parallel_envs": 1}) == {}
    # a setting the file does not hold counts as its default (MetaWorld's max_steps), else as None
    save_partial(path, {"episodes": 2}, cells)
    assert load_partial(path, {"episodes": 2, "max_steps": 500}, defaults={"max_steps": 500}) == cells
    assert load_partial(path, {"episodes": 2, "max_steps": 30}, defaults={"max_steps": 500}) == {}
    assert load_partial(path, {"episodes": 2, "max_steps": 500}) == {}


# -- end to end (simulator) -------------------------------------------------------------------------------------
@pytest.mark.sim
@pytest.mark.slow
def test_tiny_end_to_end_run_resume_and_expert(tiny, tmp_path: Path) -> None:
    collect_tiny(tiny, "a4:e4,a4:e5,a5:e4")

    # A: uninterrupted
    a = run_cli(*run_args(tiny), *TINY)
    assert a.returncode == 0, a.stderr[-3000:]
    run_a = tiny["out"] / "canonical" / "cross-domain" / "hpt" / "seed0"
    m = json.loads((run_a / "metrics.json").read_text())
    assert m["complete"] is True and m["suite"] == "grid" and m["method"] == "hpt"
    assert m["group"] == "cross-domain" and m["protocol"] == "canonical" and m["seed"] == 0
    assert m["train_steps"] == 6 and m["profile"] == "quick"
    assert list(m["cells"]) == ["a5:e5"]
    c = m["cells"]["a5:e5"]
    assert c["episodes"] == 2 and 0 <= c["successes_at_end"] <= 2 and c["success_once"] == c["successes_once"] / 2
    assert m["avg_success_once"] == c["success_once"]
    assert m["timing"]["train_s"] > 0 and m["timing"]["eval_s"] > 0 and m["timing"]["samples_per_s"] > 0
    assert {"command", "commit", "versions", "machine"} <= set(m["provenance"])
    demos = m["provenance"]["demos"]  # the training cells' demonstration fingerprints
    assert sorted(demos) == ["a4:e4", "a4:e5", "a5:e4"] and all(len(v) == 16 for v in demos.values())
    assert m["grid_hash"] == load_grid(tiny["grid"]).hash() and len(m["split_hash"]) == 12
    cfg = yaml.safe_load((run_a / "config.yaml").read_text())
    assert cfg["train"]["steps"] == 6 and cfg["split"]["test"] == ["a5:e5"]
    assert (run_a / "train_log.csv").read_text().count("\n") == 1 + 3  # header + steps 2, 4, 6
    assert "a5:e5" in a.stdout  # the per-cell table

    # a complete run is reported and skipped; a different config in the same folder is refused
    again = run_cli(*run_args(tiny), *TINY)
    assert again.returncode == 0 and "already complete" in again.stdout
    clash = run_cli(*run_args(tiny), *TINY[:-2])  # parallel_envs differs
    assert clash.returncode == 2 and "different config" in clash.stderr
    assert json.loads((run_a / "metrics.json").read_text()) == m

    # a complete base run committed without its (git-ignored) checkpoint: MoDP says so and writes nothing
    bare = tmp_path / "bare"
    shutil.copytree(run_a, bare / "canonical" / "cross-domain" / "hpt" / "seed0", ignore=shutil.ignore_patterns("*.pt"))
    gone = run_cli(*run_args(tiny, "modp", out=bare), *TINY)
    assert gone.returncode == 2 and "whose checkpoint is not there" in gone.stderr, gone.stderr[-2000:]
    assert not (bare / "canonical" / "cross-domain" / "modp").exists()

    # B: killed (SIGKILL) after step 5 -- the last checkpoint is step 3 -- then rerun
    out_b = tmp_path / "runs_b"
    args_b = [*run_args(tiny, out=out_b), *TINY]
    killed = run_cli(*args_b, die_at=5)
    assert killed.returncode == -signal.SIGKILL
    run_b = out_b / "canonical" / "cross-domain" / "hpt" / "seed0"
    assert not (run_b / "metrics.json").exists()
    resumed = run_cli(*args_b)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert "resumed from step 3" in resumed.stdout
    mb = json.loads((run_b / "metrics.json").read_text())
    assert stable(mb) == stable(m)  # success figures and final losses exactly
    assert mb["timing"]["resumed_from_step"] == 3

    # the scripted expert through the same evaluation code
    e = run_cli(*run_args(tiny, "expert"), "--episodes", "2")
    assert e.returncode == 0, e.stderr[-3000:]
    me = json.loads((tiny["out"] / "canonical" / "cross-domain" / "expert" / "seed0" / "metrics.json").read_text())
    assert me["train_steps"] == 0 and me["cells"]["a5:e5"]["successes_once"] == 2


@pytest.mark.sim
@pytest.mark.parametrize("interface", ["per-agent", "shared"])
def test_mlp_runs_end_to_end_under_each_interface(tiny, interface: str) -> None:
    collect_tiny(tiny, "a4:e4,a4:e5,a5:e4")
    r = run_cli(*run_args(tiny, "mlp"), *TINY, "--set", f"interface={interface}", "--set", "eval.seeds=selection")
    assert r.returncode == 0, r.stderr[-3000:]
    run = tiny["out"] / "canonical" / "cross-domain" / "mlp" / "seed0"
    m = json.loads((run / "metrics.json").read_text())
    assert m["method"] == "mlp" and m["interface"] == interface and m["eval_seeds"] == "selection"
    assert m["cells"]["a5:e5"]["episodes"] == 2
    t = m["timing"]  # the evaluation's rate beside the simulator's own in the same run
    assert 0 < t["eval_rate_vs_sim"] <= 1 and t["eval_sim_steps_per_s"] >= t["eval_env_steps_per_s"] > 0
    assert "% of the simulator's" in r.stdout
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    assert cfg["policy"] == "mlp" and cfg["interface"] == interface and cfg["train"]["batch_per_cell"] == 4
    done = json.loads((run / "eval_cells.json").read_text())
    assert done["seed_set"] == "selection"


def test_bad_interface_and_seed_set_exit_2_and_write_nothing(tiny, tmp_path: Path) -> None:
    garbage = tmp_path / "garbage.pth"
    garbage.write_bytes(b"not a checkpoint")
    for bad, msg in [
        (["--set", "interface=joint"], "interface: unknown interface 'joint'"),
        (["--set", "eval.seeds=test"], "eval.seeds: expected one of evaluation, selection"),
        (["--set", "train.batch_per_cell=-1"], "train.batch_per_cell"),
        (["--set", "train.batch_size=0"], "train.batch_size"),
        (["--set", "model.width=0"], "model.width: must be >= 1"),
        (["--init", str(garbage)], "--init: policy 'mlp' has no trunk"),
    ]:
        r = _invoke([*run_args(tiny, "mlp"), *bad])
        assert r.exit_code == 2, (bad, r.output)
        assert msg in " ".join(r.output.split()), (bad, r.output)
    assert not tiny["out"].exists()


# -- --init (no simulator) ----------------------------------------------------------------------------------------
def _hpt_format_trunk(trunk, prefix: str = "trunk.") -> dict:
    """Our trunk's weights under liruiw/HPT's ``trunk.pth`` names (SimpleTransformer with add_bias_kv)."""
    import torch

    out = {}
    for k, v in trunk.state_dict().items():
        if k.startswith("ln_f."):
            continue  # HPT has no final norm
        k = k.replace("ln1.", "norm_1.").replace("ln2.", "norm_2.").replace("fc1.", "mlp.fc1.")
        out[prefix + k.replace("fc2.", "mlp.fc2.")] = v.clone()
    for i in range(len(trunk.blocks)):
        out[f"{prefix}blocks.{i}.attn.bias_k"] = torch.zeros(1, 1, trunk.d_model)
        out[f"{prefix}blocks.{i}.attn.bias_v"] = torch.zeros(1, 1, trunk.d_model)
    return out


def test_init_loads_an_official_format_trunk_and_rejects_a_mismatch(tmp_path: Path) -> None:
    import torch
    from rich.console import Console

    from modp_bench.models.hpt import HPTPolicy, ModelConfig
    from modp_bench.pipeline import load_pretrained_trunk

    dims = ({"a4": 31}, {"e4": 10}, {"a4": 7})
    torch.manual_seed(1)
    donor = HPTPolicy(ModelConfig(n_blocks=2), *dims)
    path = tmp_path / "trunk.pth"
    torch.save(_hpt_format_trunk(donor.trunk), path)
    torch.manual_seed(2)
    target = HPTPolicy(ModelConfig(n_blocks=2), *dims)
    ln_f = target.trunk.ln_f.weight.clone()
    load_pretrained_trunk(target, path, Console(quiet=True))
    for k, v in donor.trunk.state_dict().items():
        if not k.startswith("ln_f."):
            assert torch.equal(target.trunk.state_dict()[k], v), k
    assert torch.equal(target.trunk.ln_f.weight, ln_f)
    # the digest a run records of its trunk: the same for the same weights, another for others
    from modp_bench.pipeline import check_init

    torch.save(_hpt_format_trunk(donor.trunk), tmp_path / "copy.pth")
    assert check_init(path) == check_init(tmp_path / "copy.pth") and len(check_init(path)) == 16
    torch.manual_seed(3)
    torch.save(_hpt_format_trunk(HPTPolicy(ModelConfig(n_blocks=2), *dims).trunk), tmp_path / "other.pth")
    assert check_init(tmp_path / "other.pth") != check_init(path) and check_init(None) is None
    # a full policy state dict ("trunk.trunk.") and our own checkpoint format load the same way
    torch.save({"state_dict": _hpt_format_trunk(donor.trunk, "trunk.trunk.")}, tmp_path / "full.pth")
    load_pretrained_trunk(HPTPolicy(ModelConfig(n_blocks=2), *dims), tmp_path / "full.pth", Console(quiet=True))
    # a 4-block model cannot take a 2-block trunk; d=64 cannot take d=128
    with pytest.raises(BenchError, match="fewer blocks"):
        load_pretrained_trunk(HPTPolicy(ModelConfig(n_blocks=4), *dims), path, Console(quiet=True))
    with pytest.raises(BenchError, match="shape"):
        load_pretrained_trunk(HPTPolicy(ModelConfig(n_blocks=2, d_model=64), *dims), path, Console(quiet=True))
    # pickled code is refused (weights_only=True)
    bad = tmp_path / "evil.pth"
    torch.save({"x": Path("/")}, bad)
    with pytest.raises(BenchError, match="not a plain-tensor checkpoint") as err:
        load_pretrained_trunk(target, bad, Console(quiet=True))
    assert "\n" not in str(err.value) and "weights_only=False" not in str(err.value)  # one line, no unsafe hint
    (tmp_path / "garbage.pth").write_bytes(b"not a checkpoint at all")
    with pytest.raises(BenchError, match="not a plain-tensor checkpoint") as err:
        load_pretrained_trunk(target, tmp_path / "garbage.pth", Console(quiet=True))
    assert "\n" not in str(err.value)


def test_a_run_reuses_the_identical_training_of_another_group(tmp_path: Path) -> None:
    """reuse_training copies a finished sibling's checkpoint when only what is evaluated differs (the oracle's
    groups); another training config or another set of training cells trains afresh."""
    from rich.console import Console

    from modp_bench.run_folder import reuse_training, write_config, write_metrics

    def cfg(group: str, train: list, test: list, lr: float = 1e-3) -> dict:
        return {
            "method": "oracle",
            "train_on_test": True,
            "train": {"steps": 5, "lr": lr},
            "group": group,
            "split": {"hash": group, "train": train, "test": test},
            "eval": {"episodes": 3},
            "eval_cells": test,
            "demos": f"demos-{group}",
        }

    first = tmp_path / "canonical" / "cross-env" / "oracle" / "seed0"
    write_config(first, cfg("cross-env", ["a1:e1", "a2:e1"], ["a1:e2"]), Path("oracle.yaml"))
    (first / "checkpoint.pt").write_bytes(b"weights")
    (first / "train_log.csv").write_text("step,loss\n5,0.1\n")
    here = tmp_path / "canonical" / "cross-agent" / "oracle" / "seed0"
    same = cfg("cross-agent", ["a1:e2", "a1:e1"], ["a2:e1"])
    assert reuse_training(here, same, Console()) is None  # the sibling has not finished
    write_metrics(first, {"complete": True})
    for other in (cfg("cross-agent", ["a1:e2", "a1:e1"], ["a2:e1"], lr=2e-3), cfg("cross-agent", ["a1:e1"], ["a2:e1"])):
        assert reuse_training(here, other, Console()) is None and not (here / "checkpoint.pt").exists()
    assert reuse_training(tmp_path / "canonical" / "cross-agent" / "hpt" / "seed0", same, Console()) is None
    assert reuse_training(here, same, Console()) == first
    assert (here / "checkpoint.pt").read_bytes() == b"weights" and (here / "train_log.csv").exists()
    assert reuse_training(here, same, Console()) is None  # a checkpoint of its own already


def test_other_demonstrations_are_neither_resumed_nor_reused(tmp_path: Path) -> None:
    """A checkpoint records the per-cell fingerprints of its demonstrations: resuming it on others is refused
    (naming the cells), and a sibling trained on others is not reused."""
    from rich.console import Console

    from modp_bench.pipeline import check_resumed_demos
    from modp_bench.run_folder import reuse_training, write_config, write_metrics

    cfg = {"method": "oracle", "train_on_test": True, "train": {"steps": 5}, "split": {"train": ["a1:e1"]}}
    trained = {"a1:e1": "0123456789abcdef", "a2:e1": "fedcba9876543210"}
    first = tmp_path / "canonical" / "cross-env" / "oracle" / "seed0"
    write_config(first, {**cfg, "group": "cross-env"}, Path("oracle.yaml"))
    torch.save({"extra": {"demos": trained}}, first / "checkpoint.pt")
    (first / "train_log.csv").write_text("step,loss\n5,0.1\n")
    write_metrics(first, {"complete": True})

    check_resumed_demos(first, dict(trained))
    other = {**trained, "a2:e1": "ffffffffffffffff"}
    with pytest.raises(BenchError, match=r"1 cell\(s\) \(a2:e1\)") as err:
        check_resumed_demos(first, other)
    assert err.value.file == str(first / "checkpoint.pt") and err.value.field == "extra.demos"
    with pytest.raises(BenchError, match=r"a3:e1"):
        check_resumed_demos(first, {**trained, "a3:e1": "0000000000000000"})

    here = tmp_path / "canonical" / "cross-agent" / "oracle" / "seed0"
    same = {**cfg, "group": "cross-agent"}
    assert reuse_training(here, same, Console(quiet=True), other) is None
    assert not (here / "checkpoint.pt").exists()
    assert reuse_training(here, same, Console(quiet=True), dict(trained)) == first

    torch.save({"extra": {}}, first / "checkpoint.pt")  # a checkpoint from before fingerprints
    check_resumed_demos(first, other)
