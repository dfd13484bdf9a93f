"""``modp-bench collect --suite metaworld``: scripted MetaWorld demonstrations, one HDF5 + JSON pair per task.

Each task's demonstrations come from ``metaworld.policies`` run closed-loop on episodes seeded from
``MW_DEMO_SEED_START`` upward (never reaching ``MW_EVAL_SEED_START``); an episode stops at its first success or at
500 steps, and only successful episodes are kept (failed seeds are skipped and counted in the JSON).

Store (``<out>/<task>.h5`` + ``<out>/<task>.json``, same conventions as the grid's store):

- HDF5 attrs ``format = "modp-bench/metaworld-demos"``, ``version``, ``task``; one group ``traj_<i>`` per kept
  episode with ``obs [T+1, 39]`` (float32, the final observation included), ``actions [T, 4]`` (float32, clipped to
  [-1, 1]), ``success``/``terminated``/``truncated [T]`` and attrs ``seed``, ``success``;
- JSON with ``env_info`` (gym id, kwargs, the obs split), ``episodes[*]`` (``episode_id``, ``episode_seed``,
  ``elapsed_steps``, ``success``), the seeds tried and failed, timing and provenance, and ``complete: true``.

A task is written to ``*.tmp`` files and renamed, HDF5 first and JSON last: the JSON is the completion marker, so
a killed collection resumes at the first task without a complete pair.
"""

from __future__ import annotations

import json
import os
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np

from ..data.store import Episode
from ..errors import BenchError, check_out_dir, ensure_dir
from ..seeds import MW_DEMO_SEED_START, MW_EVAL_SEED_START
from .env import (
    ACTION_DIM,
    AGENT_INDEX,
    AGENT_OBS_DIM,
    ENV_GYM_ID,
    ENV_INDEX,
    ENV_OBS_DIM,
    MAX_STEPS,
    OBS_DIM,
    rollout,
    scripted_policy,
    split_obs,
)
from .tasks import check_installed, parse_tasks

FORMAT = "modp-bench/metaworld-demos"
VERSION = 1
DEFAULT_EPISODES = 40
DEFAULT_OUT = Path("data/metaworld")  # under the current folder, as every data path (docs/architecture.md)
# Give up on a task after this many failed seeds in a row (the experts succeed ~98% of the time).
MAX_CONSECUTIVE_FAILURES = 50


def task_paths(demos_dir: Path, task: str) -> tuple[Path, Path]:
    return Path(demos_dir) / f"{task}.h5", Path(demos_dir) / f"{task}.json"


def _collect_cmd_hint(task: str, demos_dir: Path) -> str:
    out = "" if Path(demos_dir).resolve() == DEFAULT_OUT.resolve() else f" --out {demos_dir}"
    return f"modp-bench collect --suite metaworld --tasks {task}{out}"


# ---- reading -------------------------------------------------------------------------------------------------


def read_task_json(demos_dir: Path, task: str) -> dict:
    """The task's JSON sidecar, checked: BenchError naming the file when missing, foreign or incomplete."""
    h5_path, json_path = task_paths(demos_dir, task)
    hint = _collect_cmd_hint(task, demos_dir)
    if not json_path.exists():
        what = "collection incomplete (HDF5 without its JSON)" if h5_path.exists() else "no demonstrations"
        raise BenchError(f"{what} for task {task}: run `{hint}`", json_path, "demos")
    try:
        meta = json.loads(json_path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise BenchError(f"unreadable JSON ({exc}); delete it and run `{hint}`", json_path, "demos") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise BenchError(f"not a modp-bench MetaWorld demo file (format != {FORMAT!r})", json_path, "format")
    if meta.get("task") != task:
        raise BenchError(f"file holds task {meta.get('task')!r}, expected {task!r}", json_path, "task")
    if not meta.get("complete"):
        raise BenchError(f"collection incomplete: run `{hint}`", json_path, "complete")
    return meta


def load_task_rollouts(demos_dir: Path, task: str, limit: int | None = None) -> list[dict]:
    """Raw episodes of a task: dicts with ``obs [T+1, 39]``, ``actions [T, 4]``, ``seed``, ``success``."""
    import h5py

    h5_path, json_path = task_paths(demos_dir, task)
    meta = read_task_json(demos_dir, task)
    if not h5_path.exists():
        raise BenchError(f"missing; run `{_collect_cmd_hint(task, demos_dir)}`", h5_path, "demos")
    episodes = meta.get("episodes", [])
    if limit is not None:
        episodes = episodes[:limit]
    out = []
    try:
        with h5py.File(h5_path, "r") as f:
            if f.attrs.get("format") != FORMAT or f.attrs.get("task") != task:
                raise BenchError(f"not a modp-bench MetaWorld demo file for {task}", h5_path, "format")
            n_groups = sum(1 for k in f if k.startswith("traj_"))
            if n_groups != len(meta["episodes"]):
                raise BenchError(
                    f"truncated: {n_groups} episodes in the HDF5, {len(meta['episodes'])} in {json_path.name}",
                    h5_path,
                    "episodes",
                )
            for ep in episodes:
                key = f"traj_{ep['episode_id']}"
                if key not in f:
                    raise BenchError(f"truncated: group {key} missing", h5_path, key)
                g = f[key]
                obs, actions = np.asarray(g["obs"], np.float32), np.asarray(g["actions"], np.float32)
                t = actions.shape[0]
                if obs.shape != (t + 1, OBS_DIM) or actions.shape != (t, ACTION_DIM) or t == 0:
                    raise BenchError(
                        f"bad shapes obs {obs.shape} / actions {actions.shape} (expected [T+1, {OBS_DIM}] / "
                        f"[T, {ACTION_DIM}])",
                        h5_path,
                        key,
                    )
                out.append(
                    {"obs": obs, "actions": actions, "seed": int(g.attrs["seed"]), "success": bool(g.attrs["success"])}
                )
    except OSError as exc:
        hint = _collect_cmd_hint(task, demos_dir)
        raise BenchError(
            f"cannot read HDF5 (truncated or not HDF5: {exc}); delete it and run `{hint}`",
            h5_path,
            "demos",
        ) from None
    return out


def load_task_episodes(demos_dir: Path, task: str, limit: int | None = None) -> list[Episode]:
    """A task's demonstrations as the trajectory store's :class:`~modp_bench.data.store.Episode` (the final
    observation dropped; agent/env split as :func:`modp_bench.metaworld_suite.env.split_obs`)."""
    episodes = []
    for r in load_task_rollouts(demos_dir, task, limit):
        agent_obs, env_obs = split_obs(r["obs"][:-1])
        episodes.append(
            Episode(agent_obs=agent_obs, env_obs=env_obs, actions=r["actions"], seed=r["seed"], success=r["success"])
        )
    return episodes


def task_complete(demos_dir: Path, task: str, episodes: int) -> bool:
    """True when the task has a complete store with at least ``episodes`` demonstrations."""
    try:
        meta = read_task_json(demos_dir, task)
    except BenchError:
        return False
    return len(meta.get("episodes", [])) >= episodes and task_paths(demos_dir, task)[0].exists()


# ---- writing -------------------------------------------------------------------------------------------------


def collect_task(task: str, episodes: int, out: Path, progress=None) -> dict:
    """Collect ``episodes`` successful demonstrations of one task and write its store; returns the JSON summary.

    ``progress(kept, tried)`` is called after every episode.
    """
    import h5py

    from ..provenance import collect as provenance

    out = ensure_dir(out, "--out")
    h5_path, json_path = task_paths(out, task)
    t0 = time.perf_counter()
    kept, failed = [], []
    seed = MW_DEMO_SEED_START
    streak = 0
    while len(kept) < episodes:
        if seed >= MW_EVAL_SEED_START:
            raise BenchError(f"demonstration seeds for {task} ran into the evaluation range", json_path, "seeds")
        expert = scripted_policy(task)
        r = rollout(task, seed, expert.get_action, max_steps=MAX_STEPS, stop_on_success=True)
        if r.success_once:
            kept.append(r)
            streak = 0
        else:
            failed.append(seed)
            streak += 1
            if streak >= MAX_CONSECUTIVE_FAILURES:
                raise BenchError(
                    f"the scripted expert failed {streak} seeds in a row on {task}; MetaWorld install broken?",
                    json_path,
                    "episodes",
                )
        seed += 1
        if progress is not None:
            progress(len(kept), seed - MW_DEMO_SEED_START)
    collect_s = time.perf_counter() - t0

    tmp_h5, tmp_json = h5_path.with_suffix(".h5.tmp"), json_path.with_suffix(".json.tmp")
    with h5py.File(tmp_h5, "w") as f:
        f.attrs["format"] = FORMAT
        f.attrs["version"] = VERSION
        f.attrs["task"] = task
        for i, r in enumerate(kept):
            g = f.create_group(f"traj_{i}")
            g.create_dataset("obs", data=r.obs.astype(np.float32), compression="gzip")
            g.create_dataset("actions", data=r.actions.astype(np.float32), compression="gzip")
            g.create_dataset("success", data=r.success)
            g.create_dataset("terminated", data=np.zeros_like(r.success))
            g.create_dataset("truncated", data=r.truncated)
            g.attrs["seed"] = r.seed
            g.attrs["success"] = r.success_once
    meta = {
        "format": FORMAT,
        "version": VERSION,
        "suite": "metaworld",
        "task": task,
        "env_info": {
            "env_id": ENV_GYM_ID,
            "env_kwargs": {"env_name": task, "seed": "episode_seed"},
            "max_episode_steps": MAX_STEPS,
            "obs_dim": OBS_DIM,
            "action_dim": ACTION_DIM,
            "agent_obs_index": AGENT_INDEX.tolist(),
            "env_obs_index": ENV_INDEX.tolist(),
            "agent_obs_dim": AGENT_OBS_DIM,
            "env_obs_dim": ENV_OBS_DIM,
            "expert": f"metaworld.policies.ENV_POLICY_MAP[{task!r}]",
            "stop_on_success": True,
        },
        "episodes": [
            {"episode_id": i, "episode_seed": r.seed, "elapsed_steps": r.steps, "success": True}
            for i, r in enumerate(kept)
        ],
        "target_episodes": episodes,
        "seeds_tried": seed - MW_DEMO_SEED_START,
        "failed_seeds": failed,
        "mean_steps": float(np.mean([r.steps for r in kept])) if kept else 0.0,
        "collect_s": round(collect_s, 2),
        "provenance": provenance(),
        "complete": True,
    }
    tmp_json.write_text(json.dumps(meta, indent=1))
    os.replace(tmp_h5, h5_path)
    os.replace(tmp_json, json_path)
    return meta


def _worker(task: str, episodes: int, out: str) -> dict:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    return _worker_summary(collect_task(task, episodes, Path(out)))


def collect_cmd(tasks: str, episodes: int | None, workers: int, out: Path | None) -> list[dict]:
    """Collect ``episodes`` (default :data:`DEFAULT_EPISODES`) successful demos for each task not yet complete."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    names = parse_tasks(tasks)
    n = DEFAULT_EPISODES if episodes is None else int(episodes)
    if n < 1:
        raise BenchError(f"must be at least 1, got {n}", None, "--episodes")
    if workers < 1:
        raise BenchError(f"must be at least 1, got {workers}", None, "--workers")
    out = Path(out) if out is not None else DEFAULT_OUT
    check_out_dir(out, "--out")  # too long, a file, read-only: one line before any task runs
    check_installed(names)
    console = Console(stderr=True)
    todo = [t for t in names if not task_complete(out, t, n)]
    for t in names:
        if t not in todo:
            console.print(f"[dim]{t}: complete ({out}), skipped[/dim]")
    for t in todo:
        for p in task_paths(out, t):  # stale temporaries of a killed run
            p.with_suffix(p.suffix + ".tmp").unlink(missing_ok=True)
    summaries: list[dict] = []
    t0 = time.perf_counter()
    columns = (
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[info]}"),
        TimeElapsedColumn(),
    )
    with Progress(*columns, console=console) as prog:
        overall = prog.add_task("tasks", total=len(todo), info="")
        if workers == 1:
            for t in todo:
                bar = prog.add_task(t, total=n, info="")

                def tick(kept: int, tried: int, bar=bar) -> None:
                    prog.update(bar, completed=kept, info=f"{tried} seeds tried")

                meta = collect_task(t, n, out, progress=tick)
                summaries.append(_worker_summary(meta))
                prog.remove_task(bar)
                prog.advance(overall)
        else:
            with ProcessPoolExecutor(max_workers=workers) as pool:
                futs = {pool.submit(_worker, t, n, str(out)): t for t in todo}
                for fut in as_completed(futs):
                    summaries.append(fut.result())
                    prog.update(overall, advance=1, info=futs[fut])
    wall = time.perf_counter() - t0
    for s in summaries:
        console.print(
            f"{s['task']}: {s['episodes']} demos from {s['seeds_tried']} seeds ({len(s['failed_seeds'])} failed), "
            f"mean {s['mean_steps']:.0f} steps, {s['collect_s']:.1f} s"
        )
    console.print(f"collected {len(summaries)} task(s) into {out} in {wall:.1f} s")
    return summaries


def _worker_summary(meta: dict) -> dict:
    return {k: meta[k] for k in ("task", "seeds_tried", "failed_seeds", "mean_steps", "collect_s")} | {
        "episodes": len(meta["episodes"])
    }
