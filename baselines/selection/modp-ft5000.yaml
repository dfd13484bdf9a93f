# Selection only (docs/method.md, "Choosing MoDP's setting and length"): MoDP with 5000 fine-tuning steps on
# pi_base (the hpt run, 2500 steps), for MoDP's length curve on selection episodes. Not a leaderboard method.
method: modp-ft5000
extends: modp
description: MoDP with 5000 fine-tuning steps (selection)
train:
  steps: 5000
