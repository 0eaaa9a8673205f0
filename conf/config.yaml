# Top-level config of merge-rl's apps. The schema (merge_rl/config/) type-checks every override.
defaults:
  - schema
  - road: lane_drop
  - drivers: krauss
  - scenario: default
  - algo: poca
  - collector: local
  - _self_
  - experiment: null

# the road group is the env's road, the drivers group its human drivers
env:
  road: ${road}
  drivers: ${drivers}

hydra:
  run:
    dir: runs/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
