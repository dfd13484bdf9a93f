# The equal-compute control for MoDP: pi_base (the hpt run of the same group and seed, MoDP's starting point)
# trained on with the plain HPT loss for as many optimiser steps, with as many samples per step, as MoDP's
# fine-tuning (steps_of: modp, under the same profile, suite and options: 1000 on the grid's quick profile,
# 2000 on MetaWorld; with --steps N, N), in the same schedule. MoDP and this row then differ only in what the
# fine-tuning steps train, so a MoDP gain over HPT is not just extra training. docs/method.md, "Equal compute".
method: hpt-equal-steps
extends: hpt
base_method: hpt
description: HPT at MoDP's total steps -- pi_base trained on with the HPT loss for MoDP's fine-tuning steps
steps_of: modp
