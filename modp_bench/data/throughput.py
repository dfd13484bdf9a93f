"""The raw simulator rate that ``modp-bench collect`` prints beside its own: some kept episodes of a chunk
replayed open loop in the same env (no expert, no recording)."""

from __future__ import annotations

import time
from typing import Any

import numpy as np

#: The raw-rate probe replays kept episodes until it has at least this many steps (all of them if fewer).
RAW_PROBE_MIN_STEPS = 300


def probe_episodes(kept: list[tuple[int, list[np.ndarray]]]) -> list[tuple[int, list[np.ndarray]]]:
    """The kept episodes the raw-rate probe replays: evenly spaced over the chunk, first and last included,
    as few as give ``RAW_PROBE_MIN_STEPS`` steps. (The first and last alone are ~40 steps on PushCube: under
    load their rate swung by +-10 %, more than the margin it is compared with.)"""
    if not kept:
        return []
    mean_steps = sum(len(a) for _, a in kept) / len(kept)
    count = min(len(kept), max(2, int(np.ceil(RAW_PROBE_MIN_STEPS / max(mean_steps, 1.0)))))
    idx = sorted({int(round(i)) for i in np.linspace(0, len(kept) - 1, count)})
    return [kept[i] for i in idx]


def _probe_raw_rate(env: Any, episodes: list[tuple[int, list[np.ndarray]]]) -> tuple[int, float, float, float]:
    """Replay kept episodes' actions open loop (no expert, no recording): ``(steps, wall s, CPU s, reset CPU s)``
    of ``env.step`` alone, and of the resets -- the raw simulator rate of this env and control mode on the same
    workload.

    CPU time of this process is the fair clock on a machine shared with other jobs: wall-clock rates swing
    with the neighbours' load between the probe and the collection, CPU seconds do not.
    """
    steps, wall, cpu, reset_cpu = 0, 0.0, 0.0, 0.0
    for seed, actions in episodes:
        c = time.process_time()
        env.reset(seed=seed)
        reset_cpu += time.process_time() - c
        t, c = time.perf_counter(), time.process_time()
        for a in actions:
            env.step(a)
        wall, cpu = wall + time.perf_counter() - t, cpu + time.process_time() - c
        steps += len(actions)
    return steps, wall, cpu, reset_cpu
