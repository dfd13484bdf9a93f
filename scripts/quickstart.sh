#!/usr/bin/env bash
# The small default job: check the installation and the 25-cell grid, write the splits, collect demonstrations,
# train the MLP baseline on the cross-agent group (robots evaluated on envs they never did, each seen with other
# robots), and evaluate it on the held-out cells beside its oracle (trained on those cells too) and the scripted
# experts. 5.1 CPU-minutes, 7 min 12 s wall beside a two-worker sweep (README.md, "Quick start").
# Everything goes under results/quickstart/ and data/quickstart/.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
MB=.venv/bin/modp-bench
GROUP="${GROUP:-cross-agent}"
DEMOS="${DEMOS:-data/quickstart/demos}"
RUNS="${RUNS:-results/quickstart/runs}"
EPISODES="${EPISODES:-20}"      # demonstrations per cell
EVAL_EPISODES="${EVAL_EPISODES:-10}"

$MB doctor
$MB grid --check --steps 3
$MB make-splits                   # regenerates the committed splits/ (unchanged unless the grid changed)
$MB collect --cells all --episodes "$EPISODES" --workers 2 --out "$DEMOS"
for method in mlp mlp-oracle expert; do
  $MB run --method "$method" --group "$GROUP" --episodes "$EVAL_EPISODES" --demos "$DEMOS" --out "$RUNS"
done
$MB report --runs "$RUNS" --out results/quickstart
