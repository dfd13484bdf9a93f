"""A finished run's held-out cells under each way of executing its action chunks: the first action of the newest
chunk, or ACT's temporal ensemble at given decays (docs/training.md, "What limits a2:e4").

    python scripts/chunk_execution.py RUN [--decays 0.01,-0.2] [--episodes 30] [--seeds selection]

RUN is a run folder with its checkpoint.pt (or, for a run that reused another's training, the folder named by
its metrics.json ``timing.trained_in`` under the same output root). The cells are RUN's held-out cells; each is
run through the harness (``modp_bench.evaluate``, 10 envs in lockstep) once per setting, with the same episodes.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch
import yaml

from modp_bench.errors import BenchError
from modp_bench.evaluate import evaluate
from modp_bench.grid.config import load_grid
from modp_bench.interface import get_interface
from modp_bench.pipeline import load_policy_run
from modp_bench.provenance import collect, markdown_footer
from modp_bench.run import policy_actor_factory
from modp_bench.seeds import SEED_SETS


def trained_dir(run: Path) -> Path:
    """The folder holding RUN's checkpoint: RUN itself, or the run whose training it reused."""
    if (run / "checkpoint.pt").is_file():
        return run
    try:
        trained_in = json.loads((run / "metrics.json").read_text())["timing"]["trained_in"]
    except (OSError, ValueError, KeyError, TypeError):
        raise BenchError("no checkpoint.pt, and no timing.trained_in in its metrics.json", run) from None
    # trained_in is relative to the output root: <root>/<protocol>/<group>/<method>/seed<k>
    other = run.parents[3] / trained_in
    if not (other / "checkpoint.pt").is_file():
        raise BenchError(f"the run it reused ({other}) has no checkpoint.pt", run / "metrics.json")
    return other


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path, help="a finished run folder")
    ap.add_argument("--decays", default="0.01,-0.2", help="temporal-ensemble decays, comma-separated")
    ap.add_argument("--episodes", type=int, default=30)
    ap.add_argument("--seeds", default="selection", help="evaluation | selection")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    try:
        decays = [float(d) for d in args.decays.split(",")]
        if args.seeds not in SEED_SETS:
            raise BenchError(f"expected one of {', '.join(SEED_SETS)}", None, "--seeds")
        if args.episodes < 1:
            raise BenchError("must be at least 1", None, "--episodes")
        cfg = yaml.safe_load((args.run / "config.yaml").read_text())
        grid = load_grid()
        cells = grid.parse_cells(",".join(cfg["split"]["test"]))
        net, normalizers = load_policy_run(trained_dir(args.run), torch.device("cpu"))
        interface = get_interface(cfg.get("interface", "shared"), grid)
    except ValueError:
        raise SystemExit(f"error: --decays: numbers, comma-separated (got {args.decays!r})") from None
    except OSError as exc:
        raise SystemExit(f"error: {args.run / 'config.yaml'}: {exc.strerror}") from None
    except BenchError as exc:
        raise SystemExit(f"error: {exc}") from None

    settings = [("first", 0.0)] + [("ensemble", d) for d in decays]
    rows = []
    for mode, decay in settings:
        make = policy_actor_factory(net, normalizers, torch.device("cpu"), None, interface, mode, decay)
        res, _ = evaluate(grid, cells, make, args.episodes, parallel_envs=10, progress=False, seed_set=args.seeds)
        rows.append(("first action" if mode == "first" else f"ensemble, decay {decay:g}", res))
    keys = list(rows[0][1])
    print(f"{cfg['method']} {cfg['group']} seed {cfg['seed']} ({args.run}), {args.seeds} episodes, successes of")
    print(f"{args.episodes} (success_once) per held-out cell.")
    print()
    print("| chunk execution | " + " | ".join(keys) + " | average |")
    print("|---|" + "---:|" * (len(keys) + 1))
    for name, res in rows:
        avg = sum(res[k]["success_once"] for k in keys) / len(keys)
        print(f"| {name} | " + " | ".join(str(res[k]["successes_once"]) for k in keys) + f" | {avg:.2f} |")
    print(markdown_footer(collect()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
