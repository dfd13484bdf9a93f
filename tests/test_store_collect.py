"""Trajectory store and ``modp-bench collect``: a collected cell loads as Episodes that match the live env's
split_obs, ManiSkill's replay tool replays it, an interrupted collection resumes to the same files, and
missing / truncated / foreign files give one-line errors naming file and field without being overwritten."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from modp_bench.errors import BenchError
from modp_bench.grid.config import load_grid

GRID = load_grid()
CELL = ("a5", "e4")  # Panda PushCube: the shortest episodes
N, CHUNK = 3, 2  # two chunks: the resume test can stop between them


def _collect(out: Path, **kw):
    from modp_bench.data.collect import collect_cmd

    return collect_cmd(cells="a5:e4", episodes=N, out=out, chunk_size=CHUNK, **kw)


@pytest.fixture(scope="module")
def collected(tmp_path_factory) -> Path:
    """One uninterrupted collection of CELL (the reference for the other tests; copy before editing)."""
    from modp_bench.experts.core import quiet_maniskill

    quiet_maniskill()
    out = tmp_path_factory.mktemp("demos")
    res = _collect(out)
    assert res[0].status == "collected" and res[0].episodes == N
    return out


def _copy(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


def _h5_digest(path: Path) -> dict[str, bytes]:
    """Every dataset's bytes by path (trajectory data only: this is what must not depend on a resume)."""
    import h5py

    out: dict[str, bytes] = {}
    with h5py.File(path, "r") as f:
        f.visititems(
            lambda name, obj: out.__setitem__(name, obj[()].tobytes()) if isinstance(obj, h5py.Dataset) else None
        )
    return out


@pytest.mark.sim
def test_collect_writes_episodes_that_match_the_live_env(collected):
    from modp_bench.data.store import load_cell_episodes
    from modp_bench.grid.make import cell_dims, make_cell_env, split_obs

    eps = load_cell_episodes(collected, *CELL)
    meta = json.loads((collected / "a5_e4.json").read_text())
    assert len(eps) == N and all(e.success for e in eps)
    assert [e.seed for e in eps] == [ep["episode_seed"] for ep in meta["episodes"]]
    assert sorted(e.seed for e in eps) == [e.seed for e in eps] and eps[0].seed >= 0  # demo seed range
    assert meta["modp"]["seeds_tried"] == N + meta["modp"]["discarded"]
    dims = cell_dims(GRID, *CELL)
    for e in eps:
        t = e.actions.shape[0]
        assert e.agent_obs.shape == (t, dims["agent_obs"]) and e.env_obs.shape == (t, dims["env_obs"])
        assert e.actions.shape == (t, dims["action"]) and e.actions.dtype == np.float32
    env = make_cell_env(GRID, *CELL)
    try:
        obs, _ = env.reset(seed=eps[0].seed)
        a_vec, e_vec = split_obs(obs)
        np.testing.assert_array_equal(eps[0].agent_obs[0], a_vec)
        np.testing.assert_array_equal(eps[0].env_obs[0], e_vec)
        # the first episode of a file ran first in a fresh env: replaying its actions reproduces its states exactly
        import h5py

        with h5py.File(collected / "a5_e4.h5", "r") as f:
            qpos = f["traj_0/obs/agent/qpos"][()]
        for t, a in enumerate(eps[0].actions):
            obs, *_ = env.step(a)
            np.testing.assert_array_equal(obs["agent"]["qpos"][0].numpy(), qpos[t + 1])
    finally:
        env.close()


@pytest.mark.sim
def test_maniskill_replay_tool_replays_the_file(collected, tmp_path, capsys):
    from modp_bench.replay import main

    d = _copy(collected, tmp_path / "demos")
    main(["--traj-path", str(d / "a5_e4.h5")])
    assert f"{N}/{N}=100.00% demos saved" in capsys.readouterr().out
    main(["--traj-path", str(d / "a5_e4.h5"), "--use-env-states", "--save-traj"])
    assert f"{N}/{N}=100.00% demos saved" in capsys.readouterr().out
    assert (d / "a5_e4.state_dict.pd_ee_delta_pose.physx_cpu.h5").exists()  # ManiSkill's name, ours untouched
    # the same tool as a command: every option is passed through
    import subprocess
    import sys

    r = subprocess.run(
        [sys.executable, "-m", "modp_bench", "replay", "--traj-path", str(d / "a5_e4.h5"), "--count", "1"],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0 and "1/1=100.00% demos saved" in r.stdout + r.stderr, r.stderr[-2000:]


@pytest.mark.sim
def test_interrupted_collect_resumes_to_the_same_files(collected, tmp_path):
    from modp_bench.data.collect import collect_cell
    from modp_bench.data.store import load_cell_episodes

    out = tmp_path / "demos"
    with pytest.raises(KeyboardInterrupt):
        collect_cell(None, *CELL, N, str(out), CHUNK, stop_after_chunks=1)
    partial = out / "a5_e4.partial"
    assert (partial / "progress.json").exists() and (partial / "chunk_0000.h5").exists()
    assert not (out / "a5_e4.h5").exists() and not (out / "a5_e4.json").exists()  # nothing looks complete
    with pytest.raises(BenchError) as err:
        load_cell_episodes(out, *CELL)
    assert "modp-bench collect --cells a5:e4" in str(err.value)
    # a recorded chunk damaged afterwards (truncated on disk) is dropped and collected again, same seeds
    good = (partial / "chunk_0000.h5").read_bytes()
    (partial / "chunk_0000.h5").write_bytes(good[: len(good) // 2])
    # a kill in the middle of the next chunk leaves its temporary files behind
    (partial / "chunk_0001.tmp.h5").write_bytes(b"\x89HDF\r\n garbage")
    (partial / "chunk_0001.tmp.json").write_text("{")
    res = _collect(out)
    assert res[0].status == "collected" and not partial.exists()
    assert _h5_digest(out / "a5_e4.h5") == _h5_digest(collected / "a5_e4.h5")
    ref = json.loads((collected / "a5_e4.json").read_text())
    got = json.loads((out / "a5_e4.json").read_text())
    assert got["episodes"] == ref["episodes"] and got["env_info"] == ref["env_info"]
    assert {k: got["modp"][k] for k in ("seeds_tried", "discarded_seeds", "cell_hash")} == {
        k: ref["modp"][k] for k in ("seeds_tried", "discarded_seeds", "cell_hash")
    }
    # a complete cell is skipped, and its files are left as they are
    before = (out / "a5_e4.h5").stat().st_mtime_ns
    assert _collect(out)[0].status == "skipped"
    assert (out / "a5_e4.h5").stat().st_mtime_ns == before


def test_missing_cell_names_the_collect_command(tmp_path):
    from modp_bench.data.store import load_cell_episodes

    with pytest.raises(BenchError) as err:
        load_cell_episodes(tmp_path, "a2", "e3")
    assert f"modp-bench collect --cells a2:e3 --out {tmp_path}" in str(err.value)
    assert err.value.file is not None and err.value.file.endswith("a2_e3.json")


def _edit_json(d: Path, edit) -> None:
    p = d / "a5_e4.json"
    meta = json.loads(p.read_text())
    edit(meta)
    p.write_text(json.dumps(meta))


FOREIGN = {
    "env_info.env_id": lambda m: m["env_info"].__setitem__("env_id", "PushCube-v1"),
    "env_info.env_kwargs.control_mode": lambda m: m["env_info"]["env_kwargs"].__setitem__(
        "control_mode", "pd_joint_delta_pos"
    ),
    "episodes[1].control_mode": lambda m: m["episodes"][1].__setitem__("control_mode", "pd_joint_pos"),
    "modp": lambda m: m.pop("modp"),
    "modp.complete": lambda m: m["modp"].__setitem__("complete", False),
    "modp.cell_hash": lambda m: m["modp"].__setitem__("cell_hash", "0123456789ab"),
    "modp.cell": lambda m: m["modp"].__setitem__("cell", "a4:e4"),
}


@pytest.mark.sim
@pytest.mark.parametrize("field", list(FOREIGN))
def test_foreign_json_is_refused_and_never_overwritten(collected, tmp_path, field):
    from modp_bench.data.store import load_cell_episodes

    d = _copy(collected, tmp_path / "demos")
    _edit_json(d, FOREIGN[field])
    before = {p.name: p.read_bytes() for p in d.iterdir()}
    with pytest.raises(BenchError) as err:
        load_cell_episodes(d, *CELL)
    assert err.value.field == field and err.value.file == str(d / "a5_e4.json")
    with pytest.raises(BenchError) as err:
        _collect(d)
    assert err.value.field == field
    assert {p.name: p.read_bytes() for p in d.iterdir()} == before


@pytest.mark.sim
def test_truncated_or_inconsistent_hdf5_is_refused(collected, tmp_path):
    import h5py

    from modp_bench.cli import app
    from modp_bench.data.store import load_cell_episodes

    d = _copy(collected, tmp_path / "trunc")
    h5 = d / "a5_e4.h5"
    h5.write_bytes(h5.read_bytes()[: h5.stat().st_size // 2])
    with pytest.raises(BenchError) as err:
        load_cell_episodes(d, *CELL)
    assert err.value.file == str(h5) and "truncated" in err.value.message
    before = h5.read_bytes()
    from typer.testing import CliRunner

    r = CliRunner().invoke(app, ["collect", "--cells", "a5:e4", "--episodes", str(N), "--out", str(d)])
    assert r.exit_code == 2 and "a5_e4.h5" in r.output
    assert h5.read_bytes() == before

    d = _copy(collected, tmp_path / "missing_traj")
    with h5py.File(d / "a5_e4.h5", "a") as f:
        del f[f"traj_{N - 1}"]
    with pytest.raises(BenchError) as err:
        load_cell_episodes(d, *CELL)
    assert err.value.file == str(d / "a5_e4.h5") and err.value.field == "traj_*"

    d = _copy(collected, tmp_path / "orphan")
    (d / "a5_e4.json").unlink()  # an HDF5 without its JSON is not ours to overwrite
    with pytest.raises(BenchError) as err:
        _collect(d)
    assert err.value.file == str(d / "a5_e4.h5")


@pytest.mark.sim
def test_collect_refuses_a_different_episode_count(collected, tmp_path):
    from modp_bench.data.collect import collect_cmd

    d = _copy(collected, tmp_path / "demos")
    with pytest.raises(BenchError) as err:
        collect_cmd(cells="a5:e4", episodes=N + 1, out=d, chunk_size=CHUNK)
    assert err.value.field == "modp.episodes" and f"--episodes {N}" in err.value.message


@pytest.mark.sim
def test_collect_with_two_workers(tmp_path):
    """``--workers 2``: two cells in spawned processes, both complete and loadable."""
    from modp_bench.data.collect import collect_cmd
    from modp_bench.data.store import load_cell_episodes

    res = collect_cmd(cells="a5:e4,a4:e4", episodes=1, workers=2, out=tmp_path, chunk_size=1)
    assert [(r.cell, r.status, r.episodes) for r in res] == [("a5:e4", "collected", 1), ("a4:e4", "collected", 1)]
    assert all(r.raw_steps > 0 and r.cpu_s > 0 for r in res)
    for agent in ("a5", "a4"):
        (ep,) = load_cell_episodes(tmp_path, agent, "e4")
        assert ep.success and ep.actions.shape[1] == 7


def _record(tmp: Path, cell: tuple[str, str], lean: bool, seeds: list[int], max_steps: int) -> tuple[dict, list]:
    """Record expert episodes of ``cell`` (at most ``max_steps`` steps each; odd seeds discarded) in a fresh env,
    through ManiSkill's RecordEpisode or collect's recorder; returns (HDF5 digest, JSON episodes)."""
    from mani_skill.utils.wrappers.record import RecordEpisode

    from modp_bench.data.collect import REWARD_MODE
    from modp_bench.data.recorder import _json_written_at_close, _recorder_class
    from modp_bench.experts import expert_for
    from modp_bench.grid.make import make_cell_env

    cls = _recorder_class() if lean else RecordEpisode
    kw = dict(output_dir=str(tmp), trajectory_name="t", save_video=False, save_on_reset=False, record_reward=True)
    rec = cls(make_cell_env(GRID, *cell, reward_mode=REWARD_MODE), **kw)
    expert = expert_for(GRID, *cell)
    with _json_written_at_close():
        for seed in seeds:
            obs, _ = rec.reset(seed=seed)
            expert.reset(rec, seed)
            for _ in range(max_steps):
                obs, *_ = rec.step(expert.act(rec, obs))
            rec.flush_trajectory(save=seed % 2 == 0)
    rec.close()
    return _h5_digest(tmp / "t.h5"), json.loads((tmp / "t.json").read_text())["episodes"]


@pytest.mark.sim
@pytest.mark.parametrize("cell", [("a5", "e4"), ("a1", "e1")])  # Panda PushCube; Fetch and a drawer articulation
def test_collect_recorder_writes_what_record_episode_writes(cell, tmp_path):
    """The recorder reads env states from SAPIEN and buffers steps in lists: the files must be RecordEpisode's."""
    seeds = [0, 1, 2]
    ref = _record(tmp_path / "stock", cell, False, seeds, 6)
    got = _record(tmp_path / "lean", cell, True, seeds, 6)
    assert got[0].keys() == ref[0].keys() and any("env_states" in k for k in ref[0])
    assert got == ref


@pytest.mark.sim
def test_collect_recorder_refuses_a_state_that_differs_from_get_state_dict(tmp_path, monkeypatch):
    from modp_bench.data import recorder as collect

    real = collect._StateReader.__call__

    def off_by_one_ulp(self):
        state = real(self)
        state["actors"]["cube"] = np.nextafter(state["actors"]["cube"], np.float32(np.inf))
        return state

    monkeypatch.setattr(collect._StateReader, "__call__", off_by_one_ulp)
    with pytest.raises(RuntimeError, match="disagrees with env.get_state_dict"):
        _record(tmp_path, ("a5", "e4"), True, [0], 2)


def test_append_all_matches_record_episodes_step_by_step_appends():
    from mani_skill.utils import common

    from modp_bench.data.recorder import _append_all

    rng = np.random.default_rng(0)

    def tree(rows: int) -> dict:
        return {
            "a": {"x": rng.normal(size=(rows, 1, 3)).astype(np.float32), "b": rng.random((rows, 1)) < 0.5},
            "act": rng.normal(size=(rows, 1, 4)),  # float64 buffer, float32 steps: promoted as step by step
        }

    buf = tree(3)
    steps = []
    for _ in range(5):
        s = tree(1)
        s["act"] = s["act"][0].astype(np.float32)  # a step without the env axis: append_dict_array's fix-up
        steps.append(s)
    want = {k: (dict(v) if isinstance(v, dict) else v) for k, v in buf.items()}
    want["a"] = dict(buf["a"])
    for s in steps:
        want = common.append_dict_array(want, s)
    got = _append_all({"a": dict(buf["a"]), "act": buf["act"]}, steps)
    assert list(got) == list(want) and list(got["a"]) == list(want["a"])
    for k in ("x", "b"):
        assert got["a"][k].dtype == want["a"][k].dtype and np.array_equal(got["a"][k], want["a"][k])
    assert got["act"].dtype == want["act"].dtype and np.array_equal(got["act"], want["act"])
    assert _append_all(np.zeros((1, 1)), [np.ones((1, 1)), None]) is None


@pytest.mark.sim
def test_the_process_warm_up_changes_no_trajectory(tmp_path, monkeypatch):
    # the throwaway env built before a process's first chunk is outside the timed span and must leave the
    # demonstrations byte-identical (docs/experts.md, "Throughput")
    import modp_bench.data.collect as col

    monkeypatch.setattr(col, "_PROCESS_WARMED", True)  # as in a process that has warmed up already
    cold = _collect(tmp_path / "without")
    monkeypatch.setattr(col, "_PROCESS_WARMED", False)
    warm = _collect(tmp_path / "with")
    assert cold[0].warmup_cpu_s == 0.0 and warm[0].warmup_cpu_s > 0.0 and col._PROCESS_WARMED
    assert _h5_digest(tmp_path / "with" / "a5_e4.h5") == _h5_digest(tmp_path / "without" / "a5_e4.h5")
    timing = json.loads((tmp_path / "with" / "a5_e4.json").read_text())["modp"]["timing"]
    assert timing["process_warmup_cpu_s"] == pytest.approx(warm[0].warmup_cpu_s, abs=1e-3)
    assert json.loads((tmp_path / "without" / "a5_e4.json").read_text())["modp"]["timing"]["process_warmup_cpu_s"] == 0


def test_raw_probe_replays_evenly_spaced_episodes_up_to_the_minimum_steps():
    from modp_bench.data.throughput import RAW_PROBE_MIN_STEPS, probe_episodes

    def eps(n: int, steps: int) -> list:
        return [(s, [np.zeros(7)] * steps) for s in range(n)]

    assert probe_episodes([]) == []
    short = probe_episodes(eps(50, 20))  # PushCube-like: 300 / 20 -> 15 episodes, first and last included
    seeds = [s for s, _ in short]
    assert len(seeds) == 15 and seeds[0] == 0 and seeds[-1] == 49 and seeds == sorted(set(seeds))
    assert sum(len(a) for _, a in short) >= RAW_PROBE_MIN_STEPS
    assert [s for s, _ in probe_episodes(eps(50, 400))] == [0, 49]  # long episodes: two are enough
    assert [s for s, _ in probe_episodes(eps(3, 20))] == [0, 1, 2]  # fewer steps than the minimum: all
    assert [s for s, _ in probe_episodes(eps(1, 20))] == [0]


def test_demos_fingerprint_follows_the_actions_and_seeds_not_the_dict_order():
    from modp_bench.data.store import Episode, cell_fingerprints, demos_fingerprint

    def ep(seed: int, a: float) -> Episode:
        return Episode(np.zeros((3, 2)), np.zeros((3, 1)), np.full((3, 7), a, np.float32), seed, True)

    base = {("a1", "e4"): [ep(0, 0.1), ep(1, 0.2)], ("a5", "e5"): [ep(0, 0.3)]}
    fp = demos_fingerprint(base)
    assert len(fp) == 64 and fp == demos_fingerprint(dict(reversed(list(base.items()))))
    moved = {**base, ("a5", "e5"): [ep(0, 0.3 + 1e-6)]}
    reseeded = {**base, ("a5", "e5"): [ep(7, 0.3)]}
    assert len({fp, demos_fingerprint(moved), demos_fingerprint(reseeded)}) == 3
    per_cell = cell_fingerprints(moved)
    assert list(per_cell) == ["a1:e4", "a5:e5"] and per_cell["a1:e4"] == cell_fingerprints(base)["a1:e4"]
    assert per_cell["a5:e5"] != cell_fingerprints(base)["a5:e5"] and len(per_cell["a5:e5"]) == 16


def test_provenance_names_the_cpu_and_its_vector_extensions(tmp_path):
    """A collection that differs between machines with the same packages is traced by the CPU each run records."""
    from modp_bench.provenance import cpu_model

    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nmodel name\t: AMD EPYC\nflags\t\t: fpu sse2 avx2 fma avx512f\n\nprocessor\t: 1\n")
    assert cpu_model(str(info)) == "AMD EPYC (avx512f, avx2, fma)"
    info.write_text("processor\t: 0\nmodel name\t: Some CPU\n")
    assert cpu_model(str(info)) == "Some CPU"
    assert cpu_model(str(tmp_path / "absent")) == ""
