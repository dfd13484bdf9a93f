grid_hash: 58711a01439f
group: cross-env
protocol: canonical
seed: 0
test:
- - a1
  - e5
train:
- - a1
  - e4
- - a2
  - e4
- - a2
  - e5
