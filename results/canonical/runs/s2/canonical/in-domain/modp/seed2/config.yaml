# Resolved config of `modp-bench run --method modp --group in-domain --protocol canonical --seed 2 --profile quick --out results/canonical/runs/s2 --splits splits/draws/s2 --demos /work/data/demos --set interface=shared` (method file modp.yaml).
method: modp
policy: modp
train_on_test: false
interface: shared
model_size: default
train:
  steps: 2500
  batch_size: 80
  batch_per_cell: 8
  lr: 0.002
  lr_floor: 1.0e-05
  warmup_steps: 100
  weight_decay: 0.0001
  grad_clip: 1.0
  log_every: 10
  val_every: 100
  ckpt_every: 250
  seed: 2
data:
  val_episodes: 2
eval:
  episodes: 30
  seeds: evaluation
  stop_at_success: false
  parallel_envs: 10
  cells: all
  chunk_execution: first
  ensemble_decay: 0.01
base_method: hpt
modp:
  num_prototypes: 6
  proto_dim: 64
  embedding: agent_env_mean
  encoder_hidden: 256
  aepd_loss: true
  lambda_aepd: 1.0
  lambda_cr: 1.0
  lambda_o: 0.1
  lambda_s: 0.01
  sparsity: entropy
  imitation_loss: smooth_l1
  gamma: 0.05
  route_topk: 2
  route_impl: batched
  mask_momentum: 0.9
  mask_update_every: 100
  proto_momentum: 0.0
  cell_mean_momentum: 0.9
  sensitivity_batches: 4
  prepare_batch_size: 256
  aepd_warmup_steps: 200
  aepd_warmup_lr: 0.001
  policy_prototypes: true
  agent_env_prototypes: true
profile: quick
model:
  d_model: 64
  n_blocks: 4
  n_heads: 4
  n_latents: 4
  n_input_tokens: 4
  stem_hidden: 256
  head_hidden: 256
  horizon: 8
  dropout: 0.0
  smooth_l1_beta: 0.05
suite: grid
protocol: canonical
group: in-domain
seed: 2
init: null
freeze_trunk: false
grid:
  name: modp-5x5
  hash: 8e76ff326d21
split:
  hash: 46a5b466c638
  train:
  - a1:e1
  - a1:e2
  - a1:e4
  - a1:e5
  - a2:e2
  - a2:e3
  - a2:e4
  - a2:e5
  - a3:e4
  - a3:e5
  - a4:e1
  - a4:e2
  - a4:e3
  - a4:e4
  - a4:e5
  - a5:e1
  - a5:e2
  - a5:e3
  - a5:e4
  - a5:e5
  test:
  - a1:e3
  - a2:e1
  - a3:e1
  - a3:e2
  - a3:e3
eval_cells:
- a1:e3
- a2:e1
- a3:e1
- a3:e2
- a3:e3
base_run:
  method: hpt
  seed: seed2
  digest: c31c5cd6469c84f8
demos: /work/data/demos
device: cpu
