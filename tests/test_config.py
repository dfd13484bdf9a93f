"""The one config loader (modp_bench/config.py): every section of every method file by the same rules, each
failure one line naming the file and the key, before anything is written."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from modp_bench.cli import app
from modp_bench.config import RunConfig, load_section
from modp_bench.errors import BenchError
from modp_bench.methods import check_config, resolve_method
from modp_bench.train import TrainConfig

#: (method it extends, a section edit, the key the error names, words of the message)
CASES = [
    ("hpt", {"trian": {"steps": 3}}, "trian", "unknown key"),
    ("hpt", {"train": {"stepz": 3}}, "train.stepz", "unknown key"),
    ("hpt", {"train": {"lr": "fast"}}, "train.lr", "expected float"),
    ("hpt", {"train": {"lr": ".nan"}}, "train.lr", "finite"),
    ("hpt", {"train": {"steps": 2.5}}, "train.steps", "expected int"),
    ("hpt", {"train": {"grad_clip": -1.0}}, "train.grad_clip", "must be >"),
    ("hpt", {"model": {"d_modle": 64}}, "model.d_modle", "unknown key"),
    ("hpt", {"model": {"d_model": "64"}}, "model.d_model", "expected int"),
    ("hpt", {"model": {"d_model": -16}}, "model.d_model", "must be >="),
    ("hpt", {"model": {"n_heads": 0}}, "model.n_heads", "must be >="),
    ("hpt", {"model": {"smooth_l1_beta": -1.0}}, "model.smooth_l1_beta", "must be >"),
    ("mlp", {"model": {"width": True}}, "model.width", "expected int"),
    ("hpt", {"eval": {"episods": 3}}, "eval.episods", "unknown key"),
    ("hpt", {"eval": {"episodes": 2.5}}, "eval.episodes", "expected int"),
    ("hpt", {"eval": {"chunk_execution": "all"}}, "eval.chunk_execution", "expected one of"),
    ("hpt", {"evl": {"episodes": 3}}, "evl", "unknown key"),
    ("hpt", {"data": {"val_episodes": True}}, "data.val_episodes", "expected int"),
    ("modp", {"modp": {"num_protos": 4}}, "modp.num_protos", "unknown key"),
    ("modp", {"modp": {"gamma": "0.1"}}, "modp.gamma", "expected float"),
    ("modp", {"modp": {"aepd_loss": "yes"}}, "modp.aepd_loss", "expected bool"),
    ("modp", {"modp": {"route_topk": 99}}, "modp.route_topk", "must be in"),
    ("hpt", {"train_on_test": "no"}, "train_on_test", "expected bool"),
    ("expert", {"train": {"steps": 3}}, "train", "trains nothing"),
]


def _yaml_value(v):
    return float("nan") if v == ".nan" else v


@pytest.mark.parametrize(("parent", "edit", "key", "words"), CASES, ids=[c[2] + ":" + c[3] for c in CASES])
def test_every_section_is_typed_by_one_loader(tmp_path: Path, monkeypatch, parent, edit, key, words) -> None:
    method = {"method": "edited", "extends": parent}
    method.update(
        {k: {kk: _yaml_value(vv) for kk, vv in v.items()} if isinstance(v, dict) else v for k, v in edit.items()}
    )
    (tmp_path / "edited.yaml").write_text(yaml.safe_dump(method))
    monkeypatch.setenv("MODP_BASELINES", str(tmp_path))
    raw, path = resolve_method("edited", "quick")
    with pytest.raises(BenchError) as err:
        check_config(raw, path)
    assert err.value.field == key and words in err.value.message, str(err.value)
    assert err.value.file == str(path) and "\n" not in str(err.value)

    # the command line: one line naming the file and the key, exit 2, nothing written
    out = tmp_path / "runs"
    r = CliRunner().invoke(app, ["run", "--method", "edited", "--out", str(out)])
    assert r.exit_code == 2, r.output
    line = " ".join(r.output.split())
    assert line.startswith("error:") and f"{path}: {key}:" in line and r.output.count("\n") == 1, r.output
    assert not out.exists()


def test_set_values_are_typed_before_the_loader_and_never_coerced_after() -> None:
    raw, path = resolve_method("hpt", "quick", overrides={"train.lr": "1e-4", "model.dropout": "0.1"})
    cfg = check_config(raw, path)
    assert cfg.train.lr == 1e-4 and cfg.model.dropout == 0.1
    with pytest.raises(BenchError, match="--set train.steps"):
        resolve_method("hpt", "quick", overrides={"train.steps": "many"})
    with pytest.raises(BenchError) as err:
        check_config(resolve_method("hpt", "quick", overrides={"train.lr": "nan"})[0], path)
    assert err.value.field == "train.lr" and "finite" in err.value.message


def test_the_typed_config_is_what_config_yaml_records() -> None:
    raw, path = resolve_method("modp", "quick")
    cfg = check_config(raw, path).with_run(seed=4, protocol="canonical", group="cross-env", demos="d", device="cpu")
    assert isinstance(cfg, RunConfig) and cfg.train.seed == 4 and cfg.seed == 4
    assert cfg.spec.name == "modp" and cfg.section("modp").num_prototypes == raw["modp"]["num_prototypes"]
    d = cfg.to_dict()
    assert d["train"] == {**raw["train"], "seed": 4} and d["modp"] == raw["modp"] and d["model"] == raw["model"]
    assert d["group"] == "cross-env" and d["seed"] == 4 and d["demos"] == "d"
    with pytest.raises(BenchError, match="seed: must be <="):
        cfg.with_run(seed=2**40)


def test_load_section_rules() -> None:
    assert load_section(TrainConfig, {"lr": 1}, None, "train").lr == 1.0  # an int is a float
    for bad in ({"lr": True}, {"lr": "1e-3"}, {"lr": float("inf")}, {"steps": 0}, {"lr": 1e-4, "lr_floor": 1e-3}):
        with pytest.raises(BenchError) as err:
            load_section(TrainConfig, bad, "f.yaml", "train")
        assert err.value.file == "f.yaml" and err.value.field.startswith("train.")
    with pytest.raises(BenchError, match="expected a mapping"):
        load_section(TrainConfig, [1], "f.yaml", "train")
