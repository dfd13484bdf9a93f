# Selection only (docs/method.md, "Choosing MoDP's setting and length"): MoDP with one change from
# baselines/modp.yaml, run on selection episodes to choose the leaderboard's MoDP. Not a leaderboard method.
method: modp-sel-sparse
extends: modp
description: MoDP, sparsity weight lambda_s 0.1 (selection)
modp:
  lambda_s: 0.1
