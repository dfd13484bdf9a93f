#!/usr/bin/env bash
# The small default job: check the installation and the 25-cell grid, write the splits, collect a few
# demonstrations, train HPT and MoDP briefly on one group, evaluate them on its held-out cells, and report.
# About 15 minutes on a 2-core CPU. Everything goes under results/quickstart/ and data/quickstart/.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
MB=.venv/bin/modp-bench
GROUP="${GROUP:-cross-domain}"
DEMOS="${DEMOS:-data/quickstart/demos}"
RUNS="${RUNS:-results/quickstart/runs}"
EPISODES="${EPISODES:-10}"      # demonstrations per cell
EVAL_EPISODES="${EVAL_EPISODES:-10}"
STEPS="${STEPS:-300}"

$MB doctor
$MB grid --check --steps 3
$MB make-splits                   # regenerates the committed splits/ (unchanged unless the grid changed)
$MB collect --cells all --episodes "$EPISODES" --workers 2 --out "$DEMOS"
for method in hpt modp; do
  $MB run --method "$method" --group "$GROUP" --steps "$STEPS" --episodes "$EVAL_EPISODES" \
    --demos "$DEMOS" --out "$RUNS"
done
$MB report --runs "$RUNS" --out results/quickstart
