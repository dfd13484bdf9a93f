# The equal-compute control for MoDP: pi_base (the hpt run of the same group and seed) trained on with the plain
# HPT loss for MoDP's fine-tuning steps, with as many samples per step, so that its weights see as many optimiser
# steps in all as MoDP's (steps_of: modp's own plus its base chain's, less this method's base chain: on the grid's
# quick profile 2500 + 2500, on MetaWorld's 2000 + 2000; with --steps N, N + N). A MoDP gain over it is not just
# extra training. docs/method.md, "Equal compute".
method: hpt-equal-steps
extends: hpt
description: HPT continued from pi_base for MoDP's fine-tuning steps (MoDP's total steps), the equal-compute control
base_method: hpt
steps_of: modp
