#!/usr/bin/env bash
# The MetaWorld runs of docs/metaworld.md ("Finetune columns, Table 3 and Fig. 6"), in stages; resumable (a
# complete run is skipped, a killed one resumes). Two lanes of one thread each: seeds 0 and 2 on one, 1 on the other.
#   STAGE=pretrain bash scripts/metaworld_sweep.sh  # demos of the 29 pretraining tasks, then the trunk pretrained here
#   STAGE=table1   bash scripts/metaworld_sweep.sh  # hpt, modp, hpt-equal-steps: scratch and finetune, seeds 0-2
#   STAGE=table3   bash scripts/metaworld_sweep.sh  # the three ablations in MODE (default finetune), seeds 0-2
#   STAGE=fig6     bash scripts/metaworld_sweep.sh  # K and gamma variants in MODE, seed 0
#   STAGE=fromscratch bash scripts/metaworld_sweep.sh  # Table 1 read from scratch: hpt-short + modp-from-short
#                        # against hpt-short + hpt-from-short and hpt-budget (4000 steps each in all), seeds 0-2
# then `modp-bench report --suite metaworld` (and --runs results/metaworld/from-scratch/runs --out
# results/metaworld/from-scratch for the last stage).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
PY="${PYTHON:-.venv/bin/python}"
RUNS="${RUNS:-results/metaworld/runs}"
PRETRAIN="${PRETRAIN:-results/metaworld/pretrain}"
TRUNK="$PRETRAIN/scratch/hpt/seed0/checkpoint.pt"
MODE="${MODE:-finetune}"
export MODP_THREADS=1 MODP_BASELINES=baselines/fig6:baselines/metaworld
mb() { "$PY" -m modp_bench "$@"; }
# Table 1's 21 tasks: a complete task is skipped, so every stage can ask for them.
mt21_demos() { mb collect --suite metaworld --tasks mt21 --episodes 40 --workers 2; }

one() { # method mode seed
  local init=()
  [ "$2" = finetune ] && init=(--init "$TRUNK" --freeze-trunk)
  mb run --suite metaworld --method "$1" --seed "$3" --out "$RUNS" "${init[@]}"
}
lane() { # methods modes seeds...
  local methods=$1 modes=$2; shift 2
  for seed in "$@"; do for mode in $modes; do for m in $methods; do one "$m" "$mode" "$seed"; done; done; done
}
two_lanes() { # methods modes
  lane "$1" "$2" 0 2 & a=$!
  lane "$1" "$2" 1 & b=$!
  wait "$a" && wait "$b"
}
case "${STAGE:?set STAGE=pretrain, table1, table3, fig6 or fromscratch}" in
  pretrain)
    mb collect --suite metaworld --tasks pretrain --episodes 40 --workers 2
    MODP_THREADS=2 mb run --suite metaworld --method hpt --tasks pretrain --steps 4000 \
      --set train.batch_size=232 --out "$PRETRAIN" ;;
  table1) [ -f "$TRUNK" ] || { echo "no $TRUNK: run STAGE=pretrain first" >&2; exit 2; }
    mt21_demos; two_lanes "hpt modp hpt-equal-steps" "scratch finetune" ;;
  table3) mt21_demos; two_lanes "modp-no-aepd-loss modp-no-agent-env-prototypes modp-no-policy-prototypes" "$MODE" ;;
  fig6) mt21_demos
    lane "modp-k2 modp-k4 modp-k8 modp-k10" "$MODE" 0 & a=$!
    lane "modp-gamma0.01 modp-gamma0.03 modp-gamma0.1 modp-gamma0.2" "$MODE" 0 & b=$!
    wait "$a" && wait "$b" ;;
  fromscratch) RUNS=results/metaworld/from-scratch/runs; mt21_demos; two_lanes "hpt-budget modp-from-short hpt-from-short" scratch ;;
  *) echo "STAGE must be pretrain, table1, table3, fig6 or fromscratch" >&2; exit 2 ;;
esac
