# Selection only (docs/method.md, "Choosing MoDP's setting and length"): MoDP with 500 fine-tuning steps on
# pi_base (the hpt run, 2500 steps), for MoDP's length curve on selection episodes. Not a leaderboard method.
method: modp-ft500
extends: modp
description: MoDP with 500 fine-tuning steps (selection)
train:
  steps: 500
