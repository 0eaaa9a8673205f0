# Sweeps on SLURM through Hydra's submitit launcher: one SLURM job per sweep point, each running its
# own SUMO workers (collector.workers) beside the learner. Needs: pip install -e ".[distributed]".
#   python -m merge_rl.train -m hydra/launcher=slurm hydra.launcher.partition=cpu seed=0,1,2 algo=poca,mappo
# At its time limit SLURM sends SIGTERM: training writes a final checkpoint; continue with resume=<run dir>.
defaults:
  - submitit_slurm

timeout_min: 720
nodes: 1
tasks_per_node: 1
cpus_per_task: 4  # >= collector.workers + 1 (the learner)
mem_gb: 16
