#!/usr/bin/env bash
# The runs of the headroom table (docs/interface.md, "The informative setting: a headroom rule"): hpt, mlp and
# the oracle, training seed 0, all four groups, selection episodes, under each candidate interface and protocol.
# Resumable: rerun it and complete runs are skipped. Then `python scripts/headroom_table.py`.
#   DEMOS=data/demos WORKERS=2 OUT=results/headroom bash scripts/headroom_sweep.sh
# The block candidates (their in-domain and cross-domain splits are canonical's, so only two groups run):
#   PROTOCOLS=block SWEEP_GROUPS=cross-agent,cross-env DEMOS=data/demos bash scripts/headroom_sweep.sh
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
PY="${PYTHON:-.venv/bin/python}"
DEMOS="${DEMOS:-data/demos}"
WORKERS="${WORKERS:-2}"
OUT="${OUT:-results/headroom}"
for interface in ${INTERFACES:-proprio shared per-agent}; do
  for protocol in ${PROTOCOLS:-canonical paper}; do
    "$PY" -m modp_bench sweep --protocol "$protocol" --groups "${SWEEP_GROUPS:-all}" --methods hpt,mlp,oracle --seeds 0 \
      --workers "$WORKERS" --demos "$DEMOS" --out "$OUT/$interface" \
      --set "interface=$interface" --set eval.seeds=selection
  done
done
