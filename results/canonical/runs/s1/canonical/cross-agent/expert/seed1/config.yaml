# Resolved config of `modp-bench run --method expert --group cross-agent --protocol canonical --seed 1 --profile quick --out results/canonical/runs/s1 --splits splits/draws/s1 --demos /work/data/demos` (method file expert.yaml).
method: expert
policy: expert
train_on_test: false
data:
  val_episodes: 2
eval:
  episodes: 30
  seeds: evaluation
  stop_at_success: false
  parallel_envs: 1
  cells: all
  chunk_execution: first
  ensemble_decay: 0.01
profile: quick
suite: grid
protocol: canonical
group: cross-agent
seed: 1
init: null
freeze_trunk: false
grid:
  name: modp-5x5
  hash: 8e76ff326d21
split:
  hash: 41d8d418b617
  train:
  - a1:e1
  - a1:e2
  - a1:e3
  - a1:e4
  - a1:e5
  - a2:e1
  - a2:e2
  - a2:e3
  - a2:e4
  - a2:e5
  - a3:e1
  - a3:e2
  - a3:e3
  - a3:e4
  - a3:e5
  - a4:e2
  - a4:e4
  - a4:e5
  - a5:e4
  - a5:e5
  test:
  - a4:e1
  - a4:e3
  - a5:e1
  - a5:e2
  - a5:e3
eval_cells:
- a4:e1
- a4:e3
- a5:e1
- a5:e2
- a5:e3
demos: /work/data/demos
device: cpu
