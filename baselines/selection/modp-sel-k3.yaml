# Selection only (docs/method.md, "Choosing MoDP's setting and length"): MoDP with one change from
# baselines/modp.yaml, run on selection episodes to choose the leaderboard's MoDP. Not a leaderboard method.
method: modp-sel-k3
extends: modp
description: MoDP, 3 agent and 3 env prototypes (selection)
modp:
  num_prototypes: 3
