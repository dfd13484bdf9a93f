# MoDP (paper Sec. 4, Algorithm 1): AEPD + PPD + DPR on top of the trained HPT run of the same protocol /
# group / seed (pi_base; run.py trains it first if missing). Every modp.* key is a field of
# modp_bench.models.modp.MoDPConfig; equations and the choices made where the paper is ambiguous:
# docs/method.md. Override with e.g. --set modp.num_prototypes=4 or --set modp.gamma=0.1 (Fig. 6).
method: modp
extends: hpt
policy: modp
base_method: hpt
description: MoDP -- agent/env prototypes (AEPD), masked policy prototypes (PPD), prototype routing (DPR)

train:
  # Fine-tuning steps on top of pi_base's 2500 (quick profile), chosen by MoDP's own selection curve (500, 1000,
  # 2500, 5000; results/modp-selection/shared/modp_selection.md); hpt-equal-steps gets the same (docs/method.md).
  # --steps N sets both pi_base and MoDP.
  steps: 2500

modp:
  num_prototypes: 6        # K_alpha = K_eps (Sec. 5.1); 36 policy prototypes
  proto_dim: 64            # d_alpha = d_eps (Sec. 5.1)
  embedding: agent_env_mean  # x = agent-token mean (+) env-token mean | mean (of all stem tokens); chosen on
                             # selection episodes (results/modp-selection/shared/modp_selection.md)
  encoder_hidden: 256      # two-layer ReLU heads f_alpha, f_eps
  aepd_loss: true          # Table 3 "L_AEPD"
  lambda_aepd: 1.0         # L = L_P + lambda_aepd * L_AEPD
  lambda_cr: 1.0           # Eq. 4 compositional term
  lambda_o: 0.1            # Eq. 7
  lambda_s: 0.01           # Eq. 7
  sparsity: entropy        # Eq. 6: entropy (shipped) | l1_as_printed (constant 2, zero gradient)
  imitation_loss: smooth_l1  # Eq. 11: smooth_l1 (HPT's) | mse (as printed)
  gamma: 0.05              # Eq. 9 threshold on max-normalised sensitivity
  route_topk: 2            # Eq. 10: 0 = exact mixture over all 36 pairs
  route_impl: batched      # exact mixture: batched | naive (benchmark only)
  mask_momentum: 0.9       # Eq. 12 lambda
  mask_update_every: 100   # steps between Eq. 12 updates
  proto_momentum: 0.0      # Alg. 1 line 15 for the prototypes: 0 = gradient only (AdamW's momentum)
  cell_mean_momentum: 0.9  # running mean embedding per training cell (Eq. 4 target)
  sensitivity_batches: 4   # batches for the initial masks (Eq. 9)
  prepare_batch_size: 256
  aepd_warmup_steps: 200   # L_AEPD-only steps before Eq. 9
  aepd_warmup_lr: 1.0e-3
  policy_prototypes: true  # Table 3 "Policy Prototypes"
  agent_env_prototypes: true  # Table 3 "Agent-Env Prototypes"
