# MetaWorld, the from-scratch reading of Table 1 (docs/metaworld.md): the paired control of modp-from-short --
# hpt-short (the same 500-step pi_base) continued with the plain HPT loss for modp-from-short's 3500 steps, so both
# see the same 4000 optimiser steps from one start. On MODP_BASELINES=baselines/metaworld.
method: hpt-from-short
extends: hpt
description: HPT continued from hpt-short for 3500 steps, the paired control of modp-from-short (MetaWorld)
base_method: hpt-short
suites:
  metaworld: {train.steps: 3500}
