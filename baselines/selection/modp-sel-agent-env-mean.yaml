# Selection only (docs/method.md, "Choosing MoDP's setting and length"): MoDP with one change from
# baselines/modp.yaml, run on selection episodes to choose the leaderboard's MoDP. Not a leaderboard method.
method: modp-sel-agent-env-mean
extends: modp
description: MoDP, x = agent-token mean (+) env-token mean (selection)
modp:
  embedding: agent_env_mean
