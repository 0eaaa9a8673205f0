# @package _global_
# One policy for every road: `python -m merge_rl.train experiment=general`.
# The cooperative scenario's actions and reward over a distribution of roads (conf/mix/general.yaml: the
# presets and generated roads, demand at 0.8 / 1.0 / 1.2x each road's capacity, AV shares 0.3-0.9),
# drawn per episode, with inputs that mean the same on every road (env.observation=general), SUMO's
# own lane changes off merging lanes and SUMO's own merge whenever the policy allows it
# (env.av_lane_changes=sumo_merges; docs/scenario.md).
defaults:
  - /mix@env.mix: general
  - override /scenario: cooperative

env:
  observation: general
  av_lane_changes: sumo_merges
  max_agents: 64  # the mix's busiest roads; AVs beyond it are left to LC2013 (counted as overflow)
algo:
  lr: 1.0e-3
  # no entropy bonus: from a prior at always-merge the bonus only added holds and ease-offs (entropy 0.11-0.16 ->
  # 0.13-0.19, validation 16.79-17.07 s after 98k steps; without it 16.61-16.66 s after 51k; lc2013 16.49)
  entropy_coeff: 0.0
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
  # start at always-merge, which under sumo_merges is lc2013 on every road: a merging-lane AV allows the merge
  # with p ~ 0.95 per decision, an AV eases off with p ~ 0.0025 on a continuing lane. Ease-offs have no measured
  # value under sumo_merges and their noise costs: at p 0.014 on continuing lanes always_merge loses 0.58 s on
  # lane_drop, at 0.05 2.27 s (experiments/sampling_noise.py, tuning seeds); a prior of -4 (p 0.018) kept p 0.014
  # after 51k steps (validation 16.61-16.66 s; this prior 16.17-16.33 s; lc2013 16.49). The cooperative prior
  # (p ~ 0.79, ease-off 0.03-0.07) started at 1.05-1.14x lc2013's delay and stayed there for 30k steps. A narrow
  # neighbour attention, as experiment=cooperative
  initial_action_logits: [0.0, 3.0, -6.0, -6.0]
  neighbour_hidden: 32
