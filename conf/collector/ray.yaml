# Collection on Ray through TorchRL's RayCollector (sync mode): `workers` remote collectors, one
# SUMO each, `cpus_per_worker` CPUs reserved for each. Needs: pip install -e ".[distributed]".
#   python -m merge_rl.train collector=ray                           # local cluster, all CPUs
#   python -m merge_rl.train collector=ray collector.ray_num_cpus=2  # local cluster of 2 CPUs
#   python -m merge_rl.train collector=ray collector.workers=4 collector.cpus_per_worker=0.5  # 2 per CPU
#     (workers x cpus_per_worker must fit the cluster's CPUs: checked before any collector starts)
#   python -m merge_rl.train collector=ray collector.address=auto collector.workers=32
#     (joins the cluster of `ray start --head` on this node; "ray://head:10001" for a remote one;
#      every node needs merge-rl installed)
backend: ray
workers: 2
cpus_per_worker: 1.0
ray_num_cpus: null
address: null
