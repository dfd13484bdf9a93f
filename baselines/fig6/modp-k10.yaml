# Fig. 6 (a): MoDP with K_alpha = K_eps = 10 prototypes (the paper's default, 6, is baselines/modp.yaml).
# On MODP_BASELINES=baselines/fig6; the report reads K from each run's config.yaml. docs/metaworld.md, "Fig. 6".
method: modp-k10
extends: modp
description: MoDP with 10 agent and 10 env prototypes (Fig. 6a)
modp:
  num_prototypes: 10
