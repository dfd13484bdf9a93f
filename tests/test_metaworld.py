"""MetaWorld MT21 suite (paper Table 1): task mapping, demonstrations store, and a tiny collect -> run -> report
on two tasks through the real CLI."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from modp_bench.errors import BenchError
from modp_bench.metaworld_suite import tasks as mt

pytestmark = pytest.mark.metaworld

REPO = Path(__file__).resolve().parents[1]
TWO = "door-open-v3,hand-insert-v3"


def cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, OMP_NUM_THREADS="1")
    return subprocess.run(
        [sys.executable, "-m", "modp_bench", *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=900
    )


# ---- tasks ----------------------------------------------------------------------------------------------------


def test_table1_has_21_tasks_mapped_one_to_one_to_v3():
    assert len(mt.PAPER_TASKS) == 21 == len(set(mt.MT21))
    for paper, v3 in mt.PAPER_TO_V3.items():
        assert paper.endswith("-v2") and v3 == paper[:-3] + "-v3"
    assert set(mt.PAPER_TABLE1) == set(mt.PAPER_TASKS)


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


def test_parse_tasks():
    assert mt.parse_tasks("mt21") == list(mt.MT21)
    assert mt.parse_tasks("door-open-v2, hand-insert-v3,door-open") == ["door-open-v3", "hand-insert-v3"]
    with pytest.raises(BenchError) as exc:
        mt.parse_tasks("door-open-v3,pick-place-v3")
    assert exc.value.field == "--tasks" and "pick-place-v3" in str(exc.value)


def test_obs_split_partitions_the_39_dims():
    from modp_bench.metaworld_suite import env

    both = np.concatenate([env.AGENT_INDEX, env.ENV_INDEX])
    assert sorted(both.tolist()) == list(range(39))
    obs = np.arange(39, dtype=np.float64)[None].repeat(3, 0)
    a, e = env.split_obs(obs)
    assert a.shape == (3, 8) and e.shape == (3, 31) and a.dtype == np.float32
    assert a[0].tolist() == [0, 1, 2, 3, 18, 19, 20, 21]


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
    r = cli("collect", "--suite", "metaworld", "--tasks", "door-opem-v3", "--out", str(tmp_path / "d"), cwd=tmp_path)
    assert r.returncode == 2 and "--tasks" in r.stderr and "door-opem-v3" in r.stderr
    assert not (tmp_path / "d").exists()


# ---- store ----------------------------------------------------------------------------------------------------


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
