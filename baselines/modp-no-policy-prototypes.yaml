# Table 3, row 2: AEPD only, a single policy. No masks: pi_base's trunk, conditioned on the prototype features
# z~_alpha (+) z~_eps through a zero-initialised linear map added to every stem token (training starts exactly
# at pi_base), trained with L_P + L_AEPD. docs/method.md, "Variants".
method: modp-no-policy-prototypes
extends: modp
description: MoDP without policy prototypes -- AEPD-conditioned single policy (Table 3)
modp:
  policy_prototypes: false
