"""The evaluation harness every method is judged by (the scripted experts included).

For each held-out cell: ``episodes`` episodes (the paper reports k/30) with seeds
:func:`modp_bench.seeds.eval_seeds` -- episode i of every cell uses seed 1_000_000 + i for every method, never a
demonstration seed. The env is the cell's env from :func:`~modp_bench.grid.make.make_cell_env`: the same control
mode, episode limit and ``info["success"]`` test as the experts and the demonstrations.

Per episode we record ``success_once`` (success at any step; primary, as HPT/MoDP) and ``success_at_end``
(success at the last step). By default an episode runs until the env's time limit truncates it (or it
terminates without success), so ``success_at_end`` means "still successful at the end"; with
``stop_at_success`` it stops at the first success like the expert runner, and then both figures coincide.

A policy predicts a chunk of actions every step and executes its first action (``eval.chunk_execution: first``,
HPT's open-loop horizon of 1), or ACT's temporal ensemble of every chunk that covers the current step
(``ensemble``, :class:`TemporalEnsemble`), de-normalised with the agent's action normaliser fitted on the
training cells.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from .data.normalize import Normalizers
from .errors import BenchError
from .experts.core import flag
from .grid.config import Grid, cell_key
from .run_folder import EVAL_CELLS
from .seeds import eval_seeds

Cell = tuple[str, str]
EVAL_PARTIAL = EVAL_CELLS
CHUNK_EXECUTION = ("first", "ensemble")
#: The key of a cell's per-episode records in ``eval_cells.json`` (not in metrics.json's cells).
PER_EPISODE = "per_episode"


class Actor(Protocol):
    """What the harness drives: the scripted expert and a policy wrapper share this interface."""

    def reset(self, env: Any, seed: int) -> None: ...

    def act(self, env: Any, obs: Any) -> np.ndarray: ...


class TemporalEnsemble:
    """ACT's temporal ensembling (Zhao et al., RSS 2023) for one episode: the action for step t is the weighted
    mean of the predictions for t in the chunks predicted at steps t-H+1 .. t, weight exp(-decay * i) with i = 0
    the oldest (ACT's ordering; its decay 0.01 weighs them almost alike, a negative decay weighs the newest
    most). Works on normalised chunks ``[H, A]``."""

    def __init__(self, decay: float) -> None:
        self.decay = decay
        self.chunks: list[torch.Tensor] = []  # oldest first

    def __call__(self, chunk: torch.Tensor) -> torch.Tensor:
        self.chunks = [*self.chunks, chunk][-chunk.shape[0] :]
        n = len(self.chunks)
        preds = torch.stack([c[n - 1 - i] for i, c in enumerate(self.chunks)])
        logw = -self.decay * torch.arange(n, dtype=preds.dtype)
        w = torch.exp(logw - logw.max())  # shifted: the same weights, no overflow for a large negative decay
        return (preds * w[:, None]).sum(0) / w.sum()


class PolicyActor:
    """Runs a policy (docs/architecture.md, "Policies") in one cell, for every suite: normalise the agent and env
    observations, execute the predicted chunks (``chunk_execution``: ``first`` action, or the temporal
    ``ensemble`` per env episode), de-normalise and decode it (:meth:`act_arrays`).
    On the grid it also splits the observation (through ``interface``, :mod:`modp_bench.interface`) and clips
    the action to the action space (:meth:`act_batch`, the lockstep harness's call)."""

    def __init__(
        self,
        policy: torch.nn.Module,
        normalizers: Normalizers,
        agent: str,
        env: str,
        device: str | torch.device = "cpu",
        record: list | None = None,
        record_cap: int = 2000,
        interface: Any = None,
        chunk_execution: str = "first",
        ensemble_decay: float = 0.01,
    ) -> None:
        normalizers.check(agent, env)
        if chunk_execution not in CHUNK_EXECUTION:
            raise ValueError(f"chunk_execution {chunk_execution!r} not one of {', '.join(CHUNK_EXECUTION)}")
        self.chunk_execution, self.ensemble_decay = chunk_execution, ensemble_decay
        self.ensembles: dict[Any, TemporalEnsemble] = {}
        self.interface = interface
        self.policy, self.agent, self.env = policy.eval(), agent, env
        self.device = torch.device(device)
        self.na = normalizers.agent_obs[agent]
        self.ne = normalizers.env_obs[env]
        self.nact = normalizers.actions[agent]
        # (agent, env, agent_obs, env_obs) of the normalised inputs, for MoDP's prototype diagnostics
        self.record, self.record_left = record, record_cap

    def split_obs(self, obs: Any) -> tuple[np.ndarray, np.ndarray]:
        """A grid observation -> (agent part, env part) as the policy was trained on them."""
        if self.interface is None:
            from .grid.make import split_obs

            return split_obs(obs)
        from .interface import obs_arrays

        a, e = self.interface.encode_obs(obs_arrays(obs), self.agent, self.env)
        return a[0], e[0]

    def reset(self, env: Any, seed: int) -> None:
        space = env.action_space
        self.low = np.asarray(space.low, np.float32).reshape(-1)
        self.high = np.asarray(space.high, np.float32).reshape(-1)
        self.start_episode(id(env))

    def start_episode(self, key: Any) -> None:
        """A new episode for the env identified by ``key`` (its chunks so far are forgotten)."""
        self.ensembles[key] = TemporalEnsemble(self.ensemble_decay)

    def act(self, env: Any, obs: Any) -> np.ndarray:
        return self.act_batch([obs], [env])[0]

    @torch.inference_mode()
    def act_arrays(self, agent_obs: np.ndarray, env_obs: np.ndarray, keys: Sequence[Any] | None = None) -> np.ndarray:
        """``[B, agent dims]``, ``[B, env dims]`` raw observations -> ``[B, action dims]`` actions in the env's
        units (decoded by the interface, not clipped). ``keys`` name each row's episode (:meth:`start_episode`),
        required under ``ensemble``."""
        a = self.na.normalize(torch.from_numpy(np.asarray(agent_obs, np.float32)).to(self.device))
        e = self.ne.normalize(torch.from_numpy(np.asarray(env_obs, np.float32)).to(self.device))
        if self.record is not None and self.record_left > 0:
            self.record.append((self.agent, self.env, a[: self.record_left].cpu(), e[: self.record_left].cpu()))
            self.record_left -= min(self.record_left, a.shape[0])
        chunk = self.policy(a, e, self.agent, self.env).float().cpu()  # [B, H, A] normalised
        if not torch.isfinite(chunk).all():
            raise BenchError(
                "the policy output a non-finite action (a NaN in its weights or in --init's trunk?); nothing more is "
                "evaluated",
                None,
                f"cell {self.agent}:{self.env}",
            )
        if self.chunk_execution == "first":
            step = chunk[:, 0]
        else:
            if keys is None or len(keys) != chunk.shape[0]:
                raise ValueError("chunk_execution 'ensemble' needs one episode key per row")
            step = torch.stack([self.ensembles[k](c) for k, c in zip(keys, chunk, strict=True)])
        actions = self.nact.denormalize(step).numpy()
        if self.interface is not None:
            actions = self.interface.decode_actions(actions, self.agent)
        return actions

    def act_batch(self, observations: list[Any], envs: list[Any]) -> list[np.ndarray]:
        """One policy call for several envs of this cell (the harness steps them in lockstep)."""
        parts = [self.split_obs(o) for o in observations]
        keys = [id(env) for env in envs]
        actions = self.act_arrays(np.stack([p[0] for p in parts]), np.stack([p[1] for p in parts]), keys)
        return list(np.clip(actions, self.low, self.high).astype(np.float32))


def run_eval_episode(
    env: Any, actor: Actor, seed: int, max_steps: int, stop_at_success: bool = False
) -> dict[str, Any]:
    """One episode; ``{"seed", "success_once", "success_at_end", "steps", "sim_s", "first_action"}`` (``sim_s``:
    seconds inside ``env.reset`` / ``env.step``, the simulator's share of the episode; ``first_action``: the action
    executed at step 0, as floats)."""
    t = time.perf_counter()
    obs, info = env.reset(seed=seed)
    sim_s = time.perf_counter() - t
    actor.reset(env, seed)
    once = success = False
    steps = 0
    first: list[float] | None = None
    while steps < max_steps:
        action = actor.act(env, obs)
        if first is None:
            first = _floats(action)
        t = time.perf_counter()
        obs, _, terminated, truncated, info = env.step(action)
        sim_s += time.perf_counter() - t
        steps += 1
        success = flag(info["success"])
        once = once or success
        if (once and stop_at_success) or flag(truncated) or (flag(terminated) and not success):
            break
    return {
        "seed": seed,
        "success_once": once,
        "success_at_end": success,
        "steps": steps,
        "sim_s": sim_s,
        "first_action": first,
    }


def _floats(action: Any) -> list[float]:
    """An action as a list of Python floats (exact: a float32 is a double, and JSON keeps doubles)."""
    return [float(v) for v in np.asarray(action).reshape(-1)]


class _Slot:
    """One env of a lockstep group and the episode it is running."""

    def __init__(self, env: Any) -> None:
        self.env = env
        self.seed: int | None = None
        self.obs: Any = None
        self.steps = 0
        self.sim_s = 0.0
        self.once = self.success = False
        self.first_action: list[float] | None = None


def run_lockstep(
    envs: list[Any], actor: Any, seeds: list[int], max_steps: int, stop_at_success: bool = False
) -> list[dict[str, Any]]:
    """The episodes of ``seeds`` on ``len(envs)`` envs of one cell stepped together, so the policy runs once per
    step for all of them (``actor.act_batch``). Each episode runs :func:`run_eval_episode`'s loop from the same
    reset; its actions equal the single-env ones up to the float rounding of a batched forward (a few ulps, which
    contacts can amplify), so results are deterministic given the seeds and ``len(envs)`` (docs/training.md,
    "Lockstep envs"). The order of results follows ``seeds``."""
    queue = list(seeds)
    results: dict[int, dict[str, Any]] = {}
    slots = [_Slot(e) for e in envs]

    def start(slot: _Slot) -> None:
        slot.seed = queue.pop(0) if queue else None
        if slot.seed is not None:
            t = time.perf_counter()
            slot.obs, _ = slot.env.reset(seed=slot.seed)
            slot.sim_s = time.perf_counter() - t
            actor.reset(slot.env, slot.seed)
            slot.steps, slot.once, slot.success, slot.first_action = 0, False, False, None

    for slot in slots:
        start(slot)
    while any(s.seed is not None for s in slots):
        active = [s for s in slots if s.seed is not None]
        actions = actor.act_batch([s.obs for s in active], [s.env for s in active])
        for slot, action in zip(active, actions, strict=True):
            if slot.first_action is None:
                slot.first_action = _floats(action)
            t = time.perf_counter()
            slot.obs, _, terminated, truncated, info = slot.env.step(action)
            slot.sim_s += time.perf_counter() - t
            slot.steps += 1
            slot.success = flag(info["success"])
            slot.once = slot.once or slot.success
            end = (slot.once and stop_at_success) or flag(truncated) or (flag(terminated) and not slot.success)
            if end or slot.steps >= max_steps:
                results[slot.seed] = {
                    "seed": slot.seed,
                    "success_once": slot.once,
                    "success_at_end": slot.success,
                    "steps": slot.steps,
                    "sim_s": slot.sim_s,
                    "first_action": slot.first_action,
                }
                start(slot)
    return [results[s] for s in seeds]


def episode_record(episode: dict[str, Any]) -> dict[str, Any]:
    """What ``eval_cells.json`` keeps of one episode: its seed, outcomes, length and first action (no timings), so
    that two evaluations can be compared episode by episode (tests/test_lockstep.py)."""
    keys = ("seed", "success_once", "success_at_end", "steps", "first_action")
    return {k: episode[k] for k in keys if k in episode}


def cell_summary(episodes: list[dict[str, Any]]) -> dict[str, Any]:
    """The per-cell entry of metrics.json (docs/architecture.md, "Run folders")."""
    n = len(episodes)
    once = sum(bool(e["success_once"]) for e in episodes)
    end = sum(bool(e["success_at_end"]) for e in episodes)
    return {
        "episodes": n,
        "successes_once": once,
        "successes_at_end": end,
        "success_once": once / n if n else 0.0,
        "success_at_end": end / n if n else 0.0,
        "mean_steps": float(np.mean([e["steps"] for e in episodes])) if n else 0.0,
    }


def evaluate(
    grid: Grid,
    cells: Sequence[Cell],
    make_actor: Callable[[str, str], Actor],
    episodes: int,
    *,
    stop_at_success: bool = False,
    parallel_envs: int = 1,
    run_dir: str | Path | None = None,
    progress: bool = True,
    console: Console | None = None,
    seed_set: str = "evaluation",
    partial: str = EVAL_PARTIAL,
) -> tuple[dict[str, dict[str, Any]], float]:
    """Evaluate every cell; returns ``({"a4:e5": summary, ...}, eval_seconds)``.

    ``parallel_envs`` > 1 steps that many envs of a cell in lockstep for an actor with ``act_batch`` (a policy:
    one forward for all of them); the scripted experts run one env. With ``run_dir``, each finished cell is
    saved to ``eval_cells.json`` with its per-episode records (:func:`episode_record`, under ``per_episode``;
    metrics.json gets the summary only) and a rerun skips it (resumable; episodes are deterministic given the
    seed and ``parallel_envs``, so the result is the same). ``seed_set`` picks the evaluation or the selection
    episodes (:mod:`modp_bench.seeds`). ``partial`` names the resumable file (another one per routing variant).
    """
    from .experts.core import quiet_maniskill
    from .grid.make import make_cell_env
    from .runtime import objects_frozen_for_gc

    quiet_maniskill()  # ManiSkill warns on every env build (no CUDA render device, actor poses) under the bar
    partial_path = Path(run_dir) / partial if run_dir is not None else None
    settings = {"episodes": episodes, "stop_at_success": stop_at_success, "parallel_envs": parallel_envs}
    settings["seed_set"] = seed_set
    done = load_partial(partial_path, settings, {"seed_set": "evaluation"}) if partial_path is not None else {}
    seeds = list(eval_seeds(episodes, seed_set))
    results: dict[str, dict[str, Any]] = {}
    eval_s = float(sum(v.get("wall_s", 0.0) for v in done.values()))
    bar = Progress(
        TextColumn("[bold]eval {task.fields[cell]}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[info]}"),
        TimeElapsedColumn(),
        console=console,
        disable=not progress,
    )
    with bar, objects_frozen_for_gc():
        for agent, env_id in cells:
            key = cell_key(agent, env_id)
            if key in done:
                results[key] = {k: v for k, v in done[key].items() if k != PER_EPISODE}
                continue
            t0 = time.perf_counter()
            task = bar.add_task("eval", total=episodes, cell=key, info="")
            actor = make_actor(agent, env_id)
            max_steps = grid.envs[env_id].max_episode_steps
            eps: list[dict[str, Any]] = []
            lockstep = hasattr(actor, "act_batch") and parallel_envs > 1
            envs = [make_cell_env(grid, agent, env_id) for _ in range(parallel_envs if lockstep else 1)]
            try:
                if lockstep:
                    # in groups of len(envs) seeds, so the bar moves and the schedule depends only on the seeds
                    for i in range(0, len(seeds), len(envs)):
                        eps += run_lockstep(envs, actor, seeds[i : i + len(envs)], max_steps, stop_at_success)
                        ok = sum(e["success_once"] for e in eps)
                        bar.update(task, completed=len(eps), info=f"success {ok}/{len(eps)}")
                else:
                    for seed in seeds:
                        eps.append(run_eval_episode(envs[0], actor, seed, max_steps, stop_at_success))
                        ok = sum(e["success_once"] for e in eps)
                        bar.update(task, advance=1, info=f"success {ok}/{len(eps)}")
            finally:
                for env in envs:
                    env.close()
            summary = cell_summary(eps)
            summary["wall_s"] = round(time.perf_counter() - t0, 3)
            summary["env_steps"] = int(sum(e["steps"] for e in eps))
            # seconds inside env.reset / env.step: the raw simulator rate of the same cells in the same run
            summary["sim_s"] = round(float(sum(e.get("sim_s", 0.0) for e in eps)), 3)
            results[key] = summary
            eval_s += summary["wall_s"]
            if partial_path is not None:
                done[key] = {**summary, PER_EPISODE: [episode_record(e) for e in eps]}
                save_partial(partial_path, settings, done)
    return results, eval_s


def load_partial(path: Path, settings: dict[str, Any], defaults: dict[str, Any] | None = None) -> dict[str, Any]:
    """The cells already evaluated by an interrupted evaluation with the same ``settings`` (``eval_cells.json``,
    MetaWorld's ``eval_tasks.json``); a setting the file lacks counts as its ``defaults`` entry, else None.
    Nothing if the file is missing or was written with other settings."""
    if not path.exists():
        return {}
    saved = json.loads(path.read_text())
    defaults = defaults or {}
    if all(saved.get(k, defaults.get(k)) == v for k, v in settings.items()):
        return saved.get("cells", {})
    return {}


def save_partial(path: Path, settings: dict[str, Any], cells: dict[str, Any]) -> None:
    """Save the cells evaluated so far with their ``settings`` (atomically: a kill leaves the previous file)."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps({**settings, "cells": cells}, indent=1))
    os.replace(tmp, path)


def averages(cells: dict[str, dict[str, Any]]) -> tuple[float, float]:
    """Mean over cells of success_once and success_at_end (each cell weighs the same, as Table 2's Avg.)."""
    if not cells:
        return 0.0, 0.0
    return (
        float(np.mean([c["success_once"] for c in cells.values()])),
        float(np.mean([c["success_at_end"] for c in cells.values()])),
    )


def results_table(title: str, cells: dict[str, dict[str, Any]]) -> Table:
    """The per-cell rich table printed by ``modp-bench run``."""
    table = Table(title=title)
    for col in ("cell", "episodes", "success_once", "success_at_end", "mean steps"):
        table.add_column(col, justify="left" if col == "cell" else "right")
    for key, c in cells.items():
        table.add_row(
            key,
            str(c["episodes"]),
            f"{c['success_once']:.2f} ({c['successes_once']}/{c['episodes']})",
            f"{c['success_at_end']:.2f} ({c['successes_at_end']}/{c['episodes']})",
            f"{c.get('mean_steps', 0.0):.0f}",
        )
    once, end = averages(cells)
    table.add_section()
    table.add_row("average", "", f"{once:.2f}", f"{end:.2f}", "")
    return table
