# @package _global_
# Cooperative merging (issue 13): `python -m merge_rl.train experiment=cooperative`.
# The scenario (conf/scenario/cooperative.yaml) with the training settings that go with it: every AV
# acts and merges may happen anywhere, so training needs no exploring holds (they exist for the
# paper's task, whose decisions that matter are rare).
defaults:
  - override /scenario: cooperative

collector:
  merge_hold_share: 0.0
