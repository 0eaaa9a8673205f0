# Sweeps on a running Ray cluster through Hydra's Ray launcher: each sweep point is a Ray task
# (started on the head node with `ray start --head`, workers joined with `ray start --address=...`;
# every node needs merge-rl installed). Needs: pip install -e ".[distributed]".
#   python -m merge_rl.train -m hydra/launcher=ray_cluster seed=0,1,2 algo=poca,mappo
# `hydra/launcher=ray` (the plugin's own config) starts a local Ray instead.
defaults:
  - ray

ray:
  init:
    address: auto
  remote:
    num_cpus: 3  # per sweep point: collector.workers SUMO processes + the learner
