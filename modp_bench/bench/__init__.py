"""``modp-bench bench``: micro-benchmarks (not tests).

``train`` (:mod:`.train`): optimiser steps/s and CPU time per sample of methods at their recipes (by default hpt,
modp and mlp, and hpt, mlp under the per-agent interface; ``--methods`` for others) on synthetic batches shaped
like the grid; writes
``results/bench_train.md``. ``modp`` (:mod:`.modp`): MoDP's routing costs. ``routing`` (:mod:`.routing`): a
trained MoDP run evaluated with its top-k routing and with the exact mixture.
"""

from __future__ import annotations

from pathlib import Path

from ..errors import BenchError, check_out_dir


def bench_cmd(
    what: str,
    steps: int,
    out: Path,
    run: Path | None = None,
    episodes: int = 30,
    grid_path: Path | None = None,
    methods: str | None = None,
) -> None:
    check_out_dir(out, "--out")  # before any work: a bench runs for minutes
    if what == "routing":
        from .routing import bench_routing

        if run is None:
            raise BenchError("the routing bench needs a MoDP run folder", None, "--run")
        bench_routing(Path(run), episodes, Path(out), grid_path=grid_path)
        return
    if steps <= 0:
        raise BenchError("must be positive", None, "--steps")
    if what == "train":
        from .train import DEFAULT_METHODS, bench_train

        bench_train(steps, Path(out), methods=methods or DEFAULT_METHODS)
    elif what == "modp":
        from .modp import bench_modp

        bench_modp(steps, Path(out))
    else:
        raise BenchError(f"unknown benchmark {what!r} (known: train, modp, routing)", None, "what")
