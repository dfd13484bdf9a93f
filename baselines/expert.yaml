# Harness validation: the scripted experts (privileged state) through the same evaluation code as every
# method; they must score >= 0.9 on every cell. Nothing is trained.
method: expert
policy: expert
description: scripted expert with privileged state (no training)
eval:
  episodes: 30
  seeds: evaluation      # evaluation | selection (disjoint seeds for choosing settings, docs/interface.md)
  stop_at_success: false
  cells: all
profiles:
  quick: {}
  paper: {}
