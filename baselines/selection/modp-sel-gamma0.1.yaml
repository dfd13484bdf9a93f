# Selection only (docs/method.md, "Choosing MoDP's setting and length"): MoDP with one change from
# baselines/modp.yaml, run on selection episodes to choose the leaderboard's MoDP. Not a leaderboard method.
method: modp-sel-gamma0.1
extends: modp
description: MoDP, mask threshold gamma 0.1 (selection)
modp:
  gamma: 0.1
