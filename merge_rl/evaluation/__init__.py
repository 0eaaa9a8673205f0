"""Evaluation wing: score policies on held-out seeds (:mod:`.evaluate`), intervals over episodes
(:mod:`.summary`), report over sweeps (:mod:`.report`), figures (:mod:`.plotting`, :mod:`.animation`).
What training shares with it lives below both: an episode's metrics in :mod:`merge_rl.envs.summary`,
the statistics in :mod:`merge_rl.stats`, the learning curve in :mod:`merge_rl.training.curves`.
Submodules are imported on use: this package imports nothing eagerly."""
