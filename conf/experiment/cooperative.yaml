# @package _global_
# Cooperative merging (issue 13): `python -m merge_rl.train experiment=cooperative`.
# The scenario (conf/scenario/cooperative.yaml) with the training settings that go with it: every AV
# acts and merges may happen anywhere, so training needs no exploring holds (they exist for the
# paper's task, whose decisions that matter are rare).
defaults:
  - override /scenario: cooperative

collector:
  merge_hold_share: 0.0
model:
  # start near always-merge (per decision: an ending-lane AV requests the merge with p ~ 0.79, any AV
  # eases off with p ~ 0.03-0.08) instead of uniform: a uniform start eases off half the time, jams the
  # road (the random rule's 33 s at high demand) and moved the wrong way in session 5 (66 s after 92k
  # steps). From this prior seed 0 reached the rules' level within 143k steps and its best checkpoint
  # (317k) is 3% under lc2013 at high (README); seed 1 stayed between always_merge and the rules in
  # 290k steps. Order: keep, merge, keep + ease off, merge + ease off.
  initial_action_logits: [0.0, 1.5, -2.5, -2.5]
