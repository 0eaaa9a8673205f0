# @package _global_
# Cooperative merging: `python -m merge_rl.train experiment=cooperative`.
# The scenario (conf/scenario/cooperative.yaml) with the training settings that go with it: every AV
# acts and merges may happen anywhere, so training needs no exploring holds (they exist for the
# paper's task, whose decisions that matter are rare).
defaults:
  - override /scenario: cooperative

collector:
  merge_hold_share: 0.0
  total_frames: 200000  # its own budget (the default scenario's main command needs fewer)
logger:
  # the best checkpoint by the team return on 4 held-out seeds, scored at every checkpoint (~3 s per
  # 5 iterations), the same traffic for each: training's episodes are random draws of a fluctuating
  # demand, whose spread (lc2013 at high: 19.3 +- 7.5 s over 10 seeds) dwarfs the gaps between
  # policies (0.6-5 s), so their latest return ranks traffic more than policies. No greedy
  # evaluation: the cooperative policy samples (the evaluation's trained_sampled).
  best_by: validation
  eval_seeds: [900, 901, 902, 903]
  eval_every: 0
model:
  # start near always-merge (per decision: an ending-lane AV requests the merge with p ~ 0.79, any AV
  # eases off with p ~ 0.03-0.08) instead of uniform: a uniform start eases off half the time, jams the
  # road (the random rule's 33 s at high demand) and moves the wrong way (66 s after 92k steps). From
  # this prior seed 0 reached the rules' level within 143k steps and its best checkpoint (317k) is 3%
  # under lc2013 at high (docs/results/cooperative.md); seed 1 stayed between always_merge and the
  # rules in 290k steps. Order: keep, merge, keep + ease off, merge + ease off.
  initial_action_logits: [0.0, 1.5, -2.5, -2.5]
  # a narrower neighbour attention (4 features per neighbour): the update costs 4-35% less CPU
  # (benchmarks/profile_update.py, noisy) and seed 1 trained at 184 steps/s instead of ~150, with the
  # same held-out delays (11.0 / 19.4 s at medium / high vs 11.1 / 20.6 and 11.4 / 19.4 at 64) and
  # fell below zipper on the validation seeds at 102k steps instead of 266k; seed 2 at 32: 11.3 /
  # 19.5 s (at 64: 12.0-13.7 / 20.8-22.9)
  neighbour_hidden: 32
