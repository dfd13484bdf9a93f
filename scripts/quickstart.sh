#!/usr/bin/env bash
# The small default job: check the installation and the 25-cell grid, write the splits, collect demonstrations,
# train the MLP baseline on the cross-agent group (robots evaluated on envs they never did, each seen with other
# robots), and evaluate it on the held-out cells beside its oracle (trained on those cells too) and the scripted
# experts (its measured cost: results/README.md, "quickstart/").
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
