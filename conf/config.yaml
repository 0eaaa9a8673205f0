# Top-level config of merge-rl's apps. The schema (merge_rl/config.py) type-checks every override.
defaults:
  - schema
  - scenario: default
  - algo: poca
  - collector: local
  - _self_
  - experiment: null

hydra:
  run:
    dir: runs/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
