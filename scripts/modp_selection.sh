#!/usr/bin/env bash
# MoDP's setting and length, chosen on selection episodes (docs/method.md, "Choosing MoDP's setting and length"),
# under the informative setting's interface and protocol. Resumable: rerun it and complete runs are skipped.
#   STAGE=settings INTERFACE=shared PROTOCOL=block DEMOS=data/demos bash scripts/modp_selection.sh
#   STAGE=length   INTERFACE=shared PROTOCOL=block DEMOS=data/demos bash scripts/modp_selection.sh
# then `python scripts/modp_selection_table.py --interface I --protocol P`. Both stages train their own pi_base (the
# hpt run of each group, seed 0, listed first so that the sweep runs it before the runs that build on it) in their
# folder; the length stage runs after baselines/modp.yaml holds the chosen setting.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
PY="${PYTHON:-.venv/bin/python}"
DEMOS="${DEMOS:-data/demos}"
WORKERS="${WORKERS:-2}"
OUT="${OUT:-results/modp-selection}"
: "${INTERFACE:?set INTERFACE (of the informative setting)}" "${PROTOCOL:?set PROTOCOL}"
case "${STAGE:?set STAGE=settings or STAGE=length}" in
  settings) methods=hpt,modp,modp-sel-agent-env-mean,modp-sel-sparse,modp-sel-k3,modp-sel-gamma0.1,modp-sel-warmup1000 ;;
  length) methods=hpt,modp-ft500,hpt-equal-ft500,modp,hpt-equal-steps,modp-ft2500,hpt-equal-ft2500,modp-ft5000,hpt-equal-ft5000 ;;
  *) echo "STAGE must be settings or length" >&2; exit 2 ;;
esac
MODP_BASELINES=baselines/selection "$PY" -m modp_bench sweep --protocol "$PROTOCOL" --groups cross-agent,cross-env \
  --methods "$methods" --seeds 0 --workers "$WORKERS" --demos "$DEMOS" --out "$OUT/$STAGE/$INTERFACE" \
  --set "interface=$INTERFACE" --set eval.seeds=selection
