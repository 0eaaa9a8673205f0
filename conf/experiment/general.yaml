# @package _global_
# One policy for every road: `python -m merge_rl.train experiment=general`.
# The cooperative scenario's actions and reward over a distribution of roads (conf/mix/general.yaml: the
# presets and generated roads, demand at 0.8 / 1.0 / 1.2x each road's capacity, AV shares 0.3-0.9),
# drawn per episode, with inputs that mean the same on every road (env.observation=general) and SUMO's
# own lane changes off merging lanes (env.av_lane_changes=sumo_off_merging; docs/scenario.md).
defaults:
  - /mix@env.mix: general
  - override /scenario: cooperative

env:
  observation: general
  av_lane_changes: sumo_off_merging
  max_agents: 64  # the mix's busiest roads; AVs beyond it are left to LC2013 (counted as overflow)
algo:
  lr: 1.0e-3
collector:
  merge_hold_share: 0.0
  total_frames: 300000
logger:
  # checkpoints scored by the team return on 8 held-out seeds, each drawing its road from the mix; the
  # handed-out one is picked on 4 of them and confirmed on the other 4 (merge_rl/training/checkpoints.py)
  best_by: validation
  eval_seeds: [900, 901, 902, 903, 904, 905, 906, 907]
  eval_every: 0
model:
  # as experiment=cooperative: start near always-merge, a narrow neighbour attention
  initial_action_logits: [0.0, 1.5, -2.5, -2.5]
  neighbour_hidden: 32
