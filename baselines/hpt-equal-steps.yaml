# The equal-compute control for MoDP: HPT trained for as many optimiser steps, with as many samples per step,
# as MoDP and its pi_base together (steps_of: modp's fine-tuning steps plus its base_method's, under the same
# profile, suite and options: on the grid's quick profile 1000 + 2500 = 3500, on MetaWorld's 2000 + 2000; with
# --steps N, 2N), so that a MoDP gain over HPT is not just extra training. docs/method.md, "Equal compute".
method: hpt-equal-steps
extends: hpt
description: HPT trained for MoDP's total steps (pi_base + fine-tuning), the equal-compute control
steps_of: modp
