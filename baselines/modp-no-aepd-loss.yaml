# Table 3, row 1: MoDP without L_AEPD. AEPD's encoder and prototypes are trained only through the routing
# weights of the imitation loss (Eq. 10-11); no AEPD warm-up, so the initial masks (Eq. 9) are weighted by
# untrained prototype weights. docs/method.md, "Variants".
method: modp-no-aepd-loss
extends: modp
description: MoDP without the AEPD loss (Table 3)
modp:
  aepd_loss: false
