"""The recipe curve of docs/training.md: success and validation loss of one method against samples per cell.

Each ``--runs DIR`` is a runs folder holding one ``<protocol>/<group>/<method>/seed<k>`` run of ``--method``
and ``--group`` (evaluated, complete); the runs differ in ``train.batch_per_cell`` (or steps). The training
figures come from the run that trained the model (``timing.trained_in`` when the run reused a sibling's
checkpoint). ``--cpu-times FILE`` adds the CPU seconds that ``/usr/bin/time -f "LABEL user %U sys %S wall %e"``
recorded around each run command, matched by the runs folder's name.

    python scripts/recipe_curve.py --runs results/selection/recipe/bpc8 --runs results/selection/recipe/bpc32 \\
        --method oracle --group cross-env [--cpu-times results/selection/recipe/cpu_times.txt] [--png FILE]
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

import yaml

from modp_bench.provenance import collect, markdown_footer


def _run(root: Path, protocol: str, group: str, method: str, seed: int) -> dict:
    path = root / protocol / group / method / f"seed{seed}"
    m = json.loads((path / "metrics.json").read_text())
    if not m.get("complete"):
        raise SystemExit(f"{path}: run not complete")
    trained = root / m["timing"]["trained_in"] if m["timing"].get("trained_in") else path
    tm = json.loads((trained / "metrics.json").read_text())
    with open(trained / "train_log.csv") as f:
        log = [r for r in csv.DictReader(f) if r["val_loss"]]
    cfg = yaml.safe_load((trained / "config.yaml").read_text())
    return {
        "label": root.name,
        "batch_per_cell": int(cfg["train"]["batch_per_cell"]),
        "steps": int(tm["train_steps"]),
        "cells": m["cells"],
        "avg": m["avg_success_once"],
        "eval_seeds": m.get("eval_seeds", "evaluation"),
        "train_s": tm["timing"]["train_s"],
        "loss": tm["final_losses"]["loss"],
        "val_loss": tm["final_losses"]["val_loss"],
        "val_curve": [(int(r["step"]), float(r["val_loss"])) for r in log],
        "trained_in": (trained.relative_to(root).as_posix() if trained != path else None),
    }


def _cpu_times(path: Path | None) -> dict[str, float]:
    out: dict[str, float] = {}
    if path is None:
        return out
    for line in path.read_text().splitlines():
        parts = line.split()
        if len(parts) == 7 and parts[1] == "user" and parts[3] == "sys":
            out[parts[0]] = float(parts[2]) + float(parts[4])
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", action="append", required=True, type=Path, help="runs folder, repeatable")
    ap.add_argument("--method", default="oracle")
    ap.add_argument("--group", default="cross-env")
    ap.add_argument("--protocol", default="canonical")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cpu-times", type=Path)
    ap.add_argument("--png", type=Path)
    args = ap.parse_args(argv)
    runs = sorted(
        (_run(r, args.protocol, args.group, args.method, args.seed) for r in args.runs),
        key=lambda r: (r["batch_per_cell"], r["steps"]),
    )
    cpu = _cpu_times(args.cpu_times)
    cells = list(runs[0]["cells"])
    header = ["samples/cell/step", "steps", "samples/cell seen", "train wall s"]
    header += ["CPU s of the command"] * bool(cpu) + ["train loss", "val loss", *cells, "average"]
    print("| " + " | ".join(header) + " |")
    print("|" + "---:|" * len(header))
    for r in runs:
        row = [str(r["batch_per_cell"]), str(r["steps"]), str(r["batch_per_cell"] * r["steps"]), f"{r['train_s']:.0f}"]
        row += [f"{cpu[r['label']]:.0f}" if r["label"] in cpu else "–"] * bool(cpu)
        row += [f"{r['loss']:.4f}", f"{r['val_loss']:.4f}", *(str(r["cells"][c]["successes_once"]) for c in cells)]
        print("| " + " | ".join(row) + f" | **{r['avg']:.2f}** |")
    print()
    seeds = sorted({r["eval_seeds"] for r in runs})
    print(
        f"`{args.method}`, {args.protocol}/{args.group}, training seed {args.seed}; successes (success_once) of 30 "
        f"episodes per held-out cell on the {'/'.join(seeds)} seeds. Train wall seconds from each training "
        "run's metrics.json; losses at the last step (validation on the held-out demonstrations). "
        + "".join(f"{r['label']} reuses the checkpoint of {r['trained_in']}. " for r in runs if r["trained_in"])
    )
    if args.png:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.6))
        for r in runs:
            xs = [s * r["batch_per_cell"] for s, _ in r["val_curve"]]
            a.plot(xs, [v for _, v in r["val_curve"]], label=f"{r['batch_per_cell']}/cell")
        a.set(xscale="log", yscale="log", xlabel="samples per cell seen", ylabel="validation loss")
        a.legend()
        b.plot([r["batch_per_cell"] for r in runs], [r["avg"] for r in runs], "o-")
        b.set(xscale="log", xlabel="samples per cell per step", ylabel=f"success ({args.group})", ylim=(0, 1))
        b.set_xticks([r["batch_per_cell"] for r in runs], [str(r["batch_per_cell"]) for r in runs])
        b.minorticks_off()
        fig.tight_layout()
        fig.savefig(args.png, dpi=90)
    print(markdown_footer(collect()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
