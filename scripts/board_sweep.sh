#!/usr/bin/env bash
# A leaderboard over split draws and training seeds (docs/report.md, "Split draws"): for each draw seed N the
# splits of PROTOCOL drawn with seed N (splits/draws/sN/, committed), then one sweep of every method into
# OUT/sN; `modp-bench report --runs OUT` pools the draws. Resumable: rerun it and complete runs are skipped.
#   PROTOCOL=block INTERFACE=shared DRAWS="0 1 2 3 4" SEEDS=draw OUT=results/informative/runs bash scripts/board_sweep.sh
# SEEDS=draw trains draw N with training seed N: under `block` a draw moves only the in-domain split, so the cross
# groups' runs of two draws at one training seed would be the same experiment twice.
#   PROTOCOL=paper DRAWS=0 SEEDS=0-2 OUT=results/paper-protocol/runs bash scripts/board_sweep.sh  # no draw: seed 0
# SWEEP_GROUPS (default all) sweeps some groups only, e.g. more draws where the board has headroom:
#   SWEEP_GROUPS=cross-agent,cross-env PROTOCOL=block INTERFACE=shared DRAWS="6 7" SEEDS=draw OUT=... bash ...
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
PY="${PYTHON:-.venv/bin/python}"
DEMOS="${DEMOS:-data/demos}"
WORKERS="${WORKERS:-2}"
METHODS="${METHODS:-hpt,modp,hpt-equal-steps,mlp,oracle,expert}"
SWEEP_GROUPS="${SWEEP_GROUPS:-all}"
: "${PROTOCOL:?set PROTOCOL}" "${OUT:?set OUT}" "${DRAWS:?set DRAWS, e.g. 0 1 2}" "${SEEDS:?set SEEDS, e.g. 0 or 0-2}"
# INTERFACE goes to the learned methods only: the expert acts on the simulator's state and has no interface key
# (a --set it does not know is refused), so with INTERFACE set it runs in a sweep of its own into the same folder.
set_interface=() learned="$METHODS" own=""
if [ -n "${INTERFACE:-}" ]; then
  set_interface=(--set "interface=$INTERFACE")
  learned=$(tr , '\n' <<<"$METHODS" | { grep -vx expert || true; } | paste -sd, -)
  if [ "$learned" != "$METHODS" ]; then own=expert; fi
fi
for draw in $DRAWS; do
  splits="splits/draws/s$draw"
  [ "$PROTOCOL" = paper ] && splits=splits
  [ "$PROTOCOL" = paper ] || "$PY" -m modp_bench make-splits --protocol "$PROTOCOL" --seed "$draw" --out "$splits"
  seeds="$SEEDS"
  [ "$SEEDS" = draw ] && seeds="$draw"
  [ -z "$learned" ] || "$PY" -m modp_bench sweep --protocol "$PROTOCOL" --splits "$splits" --groups "$SWEEP_GROUPS" \
    --methods "$learned" --seeds "$seeds" --workers "$WORKERS" --demos "$DEMOS" --out "$OUT/s$draw" "${set_interface[@]}"
  [ -z "$own" ] || "$PY" -m modp_bench sweep --protocol "$PROTOCOL" --splits "$splits" --groups "$SWEEP_GROUPS" --methods "$own" \
    --seeds "$seeds" --workers "$WORKERS" --demos "$DEMOS" --out "$OUT/s$draw"
done
