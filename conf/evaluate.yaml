# `python -m merge_rl.evaluate` and `python -m merge_rl.replay`. The schema (EvalConfig in
# merge_rl/config/evaluation.py) type-checks every override, env.* included.
defaults:
  - evaluate_schema
  - road: lane_drop
  - drivers: krauss
  - scenario: default
  - _self_

# the road group is the env's road, the drivers group its human drivers
env:
  road: ${road}
  drivers: ${drivers}

hydra:
  run:
    dir: outputs/evaluate/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/evaluate/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
