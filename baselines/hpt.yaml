# HPT (Wang et al., NeurIPS 2024), the paper's baseline (Tables 1-2). Resolved by modp_bench/methods.py;
# recipe and trade-offs: docs/training.md.
method: hpt
policy: hpt
description: HPT -- stems keyed by agent and env, shared pre-LN trunk, per-agent action-chunk heads
train_on_test: false
interface: shared          # observation / action interface: per-agent | shared | proprio (docs/interface.md)

model_size: default
model_sizes:
  # CPU default (2-core machine): d=64, 4 blocks, 4 latent tokens per stem (HPT-Small: d=128, 16, 16);
  # measured trade-offs in docs/training.md.
  default: {d_model: 64, n_blocks: 4, n_heads: 4, n_latents: 4, n_input_tokens: 4, stem_hidden: 256,
            head_hidden: 256, horizon: 8, dropout: 0.0, smooth_l1_beta: 0.05}
  # HPT-Small: d=128, 16 blocks, 8 heads (3.1M trunk parameters), 16 latents per stem.
  small: {d_model: 128, n_blocks: 16, n_heads: 8, n_latents: 16, n_input_tokens: 4, stem_hidden: 256,
          head_hidden: 256, horizon: 8, dropout: 0.0, smooth_l1_beta: 0.05}

train:
  steps: 2500
  batch_size: 80          # used only when batch_per_cell is 0: split evenly over the training cells
  batch_per_cell: 8       # samples per training cell per step, chosen on selection episodes (docs/training.md,
                          # "The recipe curve")
  lr: 2.0e-3
  lr_floor: 1.0e-5
  warmup_steps: 100
  weight_decay: 1.0e-4
  grad_clip: 1.0
  log_every: 10
  val_every: 100
  ckpt_every: 250

data:
  val_episodes: 2         # held out per training cell for the validation loss

eval:
  episodes: 30
  seeds: evaluation      # evaluation | selection (disjoint seeds for choosing settings, docs/interface.md)
  stop_at_success: false  # run to the time limit so success_at_end is meaningful
  parallel_envs: 10       # envs of a cell stepped in lockstep: one policy forward for all (CPU time)
  cells: all              # or a subset of the split's test cells, e.g. a4:e5

profiles:
  quick: {}               # the defaults above: sized for a 2-core CPU (docs/training.md)
  paper:                  # the paper's recipe (Sec. 5.1), for GPU users
    model_size: small
    train: {steps: 20000, batch_size: 1024, batch_per_cell: 0, lr: 1.0e-5, lr_floor: 1.0e-6, warmup_steps: 1000,
            val_every: 500, ckpt_every: 1000, log_every: 50}
