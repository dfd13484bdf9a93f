# Selection only (docs/method.md, "Choosing MoDP's setting and length"): MoDP with one change from
# baselines/modp.yaml, run on selection episodes to choose the leaderboard's MoDP. Not a leaderboard method.
method: modp-sel-warmup1000
extends: modp
description: MoDP, 1000 AEPD warm-up steps (selection)
modp:
  aepd_warmup_steps: 1000
