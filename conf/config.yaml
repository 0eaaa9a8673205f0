# Top-level config of merge-rl's apps. The schema (merge_rl/config.py) type-checks every override.
defaults:
  - schema
  - road: lane_drop
  - scenario: default
  - algo: poca
  - collector: local
  - _self_
  - experiment: null

# the road group is the env's road
env:
  road: ${road}

hydra:
  run:
    dir: runs/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
