# Fig. 6 (b): MoDP with mask threshold gamma = 0.2 (Eq. 9; the paper's default, 0.05, is baselines/modp.yaml).
# On MODP_BASELINES=baselines/fig6; the report reads gamma from each run's config.yaml. docs/metaworld.md, "Fig. 6".
method: modp-gamma0.2
extends: modp
description: MoDP with mask threshold gamma 0.2 (Fig. 6b)
modp:
  gamma: 0.2
