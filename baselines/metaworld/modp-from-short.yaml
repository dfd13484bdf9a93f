# MetaWorld, the from-scratch reading of Table 1 (docs/metaworld.md): MoDP trained 3500 steps on the 500-step
# pi_base hpt-short, the same 4000 steps in all as hpt-budget. On MODP_BASELINES=baselines/metaworld.
method: modp-from-short
extends: modp
description: MoDP for 3500 steps on a 500-step HPT (MetaWorld, from-scratch reading)
base_method: hpt-short
suites:
  metaworld: {train.steps: 3500}
