# A keyed MLP behaviour-cloning baseline (modp_bench/models/mlp.py): input layers keyed by agent and by env,
# a shared ReLU trunk, heads keyed by agent (or shared, by the interface), one-step actions, HPT's smooth-L1
# on the same balanced batches, normalisers, training loop and harness as HPT. docs/training.md.
method: mlp
policy: mlp
description: MLP -- input layers keyed by agent and env, shared ReLU trunk, per-agent heads
train_on_test: false
interface: shared       # observation / action interface: per-agent | shared | proprio (docs/interface.md)

model_size: default
model_sizes:
  default: {width: 256, n_layers: 3, horizon: 1, dropout: 0.0, smooth_l1_beta: 0.05}

train:
  # 300, chosen on the selection episodes (docs/interface.md, "The MLP's steps"): longer training fits the
  # training cells and loses the held-out ones (mean selection success over the groups: 100 steps 0.43,
  # 300 0.46, 1000 0.30, 3000 0.21).
  steps: 300
  batch_size: 80
  batch_per_cell: 64      # samples per training cell per step (the batch grows with the cells)
  lr: 1.0e-3
  lr_floor: 1.0e-5
  warmup_steps: 100
  weight_decay: 1.0e-4
  grad_clip: 1.0
  log_every: 10
  val_every: 100
  ckpt_every: 500

data:
  val_episodes: 2

eval:
  episodes: 30
  seeds: evaluation      # evaluation | selection (disjoint seeds for choosing settings, docs/interface.md)
  stop_at_success: false
  parallel_envs: 10
  cells: all

profiles:
  quick: {}
  paper: {}
