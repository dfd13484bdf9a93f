# MetaWorld, the from-scratch reading of Table 1 (docs/metaworld.md): HPT from scratch for the whole 4000-step
# budget of hpt-short + modp-from-short, in one schedule. On MODP_BASELINES=baselines/metaworld.
method: hpt-budget
extends: hpt
description: HPT for 4000 steps from scratch, the budget of hpt-short + modp-from-short (MetaWorld)
suites:
  metaworld: {train.steps: 4000}
