# Resolved config of `modp-bench run --method oracle --group in-domain --protocol canonical --seed 2 --profile quick --out results/canonical/runs/s2 --splits splits/draws/s2 --demos /work/data/demos --set interface=shared` (method file oracle.yaml).
method: oracle
policy: hpt
train_on_test: true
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
demos: /work/data/demos
device: cpu
