# @package _global_
# CI-sized real training on SUMO: a few iterations, small model, short episodes.
env:
  episode_s: 90.0
collector:
  workers: 2
  frames_per_batch: 240
  total_frames: 720
algo:
  epochs: 2
  minibatch_size: 120
model:
  hidden: 32
  heads: 2
logger:
  checkpoint_every: 1
  eval_every: 3
  eval_seeds: [900]
