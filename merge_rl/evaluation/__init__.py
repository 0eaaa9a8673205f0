"""Evaluation wing: score policies on held-out seeds (:mod:`.evaluate`), summarise episodes
(:mod:`.summary`, :mod:`.stats`), report over sweeps (:mod:`.report`), figures (:mod:`.plotting`,
:mod:`.animation`). Submodules are imported on use: this package imports nothing eagerly."""
