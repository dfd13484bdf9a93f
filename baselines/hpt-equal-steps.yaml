# The equal-compute control for MoDP: HPT trained for as many optimiser steps, with as many samples per step,
# as MoDP and its pi_base together (hpt's 2500 + modp's 1000 fine-tuning steps, batch_per_cell unchanged), so
# that a MoDP gain over HPT is not just extra training. docs/method.md, "Equal compute".
method: hpt-equal-steps
extends: hpt
description: HPT trained for MoDP's total steps (pi_base + fine-tuning), the equal-compute control
train:
  steps: 3500
