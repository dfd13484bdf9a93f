# MetaWorld, the from-scratch reading of Table 1 (docs/metaworld.md): a short pi_base, 500 of one 4000-step budget.
# On MODP_BASELINES=baselines/metaworld.
method: hpt-short
extends: hpt
description: HPT for 500 steps, the short pi_base of modp-from-short (MetaWorld)
suites:
  metaworld: {train.steps: 500}
