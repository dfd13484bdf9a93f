# Table 3, row 3: no agent/env prototypes. The 36 policy prototypes are routed by a learned softmax gate on
# the AEPD heads z_alpha (+) z_eps instead of w_alpha^k w_eps^l; L_AEPD stays (Table 3 ticks it), computed on
# the raw heads (no prototype projection, hence no sparsity term). docs/method.md, "Variants".
method: modp-no-agent-env-prototypes
extends: modp
description: MoDP without agent/env prototypes -- learned router over policy prototypes (Table 3)
modp:
  agent_env_prototypes: false
