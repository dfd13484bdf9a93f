"""Evaluation speed against the raw simulator, measured in the same run.

For each finished run folder given, copies its config, checkpoint and training log into a scratch runs folder
and reruns ``modp-bench run`` there: training is complete, so the run only evaluates, with the current code,
which times the seconds inside ``env.reset`` / ``env.step`` beside the whole evaluation (metrics.json:
``eval_env_steps_per_s``, ``eval_sim_steps_per_s``, ``eval_rate_vs_sim``). Prints a Markdown table, one row
per run, and checks that the success counts equal the original run's (the evaluation is deterministic).

    python scripts/eval_rate.py --scratch /tmp/eval_rate RUN_DIR [RUN_DIR ...]
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
from pathlib import Path

from modp_bench.provenance import collect, markdown_footer


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path, help="finished run folders <out>/<protocol>/<group>/<method>/seedK")
    ap.add_argument("--scratch", type=Path, required=True, help="scratch runs folder (created)")
    args = ap.parse_args(argv)
    lines = [
        "| run | cells | env steps | evaluation steps/s | simulator steps/s (same run) | ratio | same successes |",
        "|---|---:|---:|---:|---:|---:|---|",
    ]
    for run in args.runs:
        seed_dir, method_dir, group_dir, protocol_dir = run, run.parent, run.parent.parent, run.parent.parent.parent
        original = json.loads((run / "metrics.json").read_text())
        dest = args.scratch / protocol_dir.name / group_dir.name / method_dir.name / seed_dir.name
        if dest.exists():
            shutil.rmtree(dest)
        dest.mkdir(parents=True)
        for name in ("config.yaml", "checkpoint.pt", "train_log.csv"):
            if (run / name).exists():
                shutil.copy(run / name, dest / name)
        cmd = [sys.executable, "-m", "modp_bench", "run", "--method", original["method"], "--group", group_dir.name]
        cmd += ["--protocol", protocol_dir.name, "--seed", str(original["seed"]), "--out", str(args.scratch)]
        r = subprocess.run(cmd, capture_output=True, text=True)
        if r.returncode != 0:
            print(r.stderr[-2000:], file=sys.stderr)
            return 1
        m = json.loads((dest / "metrics.json").read_text())
        t = m["timing"]
        same = all(m["cells"][c]["successes_once"] == original["cells"][c]["successes_once"] for c in original["cells"])
        steps = sum(c.get("env_steps", 0) for c in m["cells"].values())
        lines.append(
            f"| {group_dir.name}/{method_dir.name}/{seed_dir.name} | {len(m['cells'])} | {steps} | "
            f"{t['eval_env_steps_per_s']:.0f} | {t['eval_sim_steps_per_s']:.0f} | {t['eval_rate_vs_sim']:.2f} | "
            f"{'yes' if same else 'NO'} |"
        )
    print("\n".join(lines))
    print(markdown_footer(collect()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
