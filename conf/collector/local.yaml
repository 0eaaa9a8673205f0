# Collection on this machine: `workers` SUMO processes (TorchRL's MultiSyncCollector; 1 = in the
# main process with TorchRL's Collector).
backend: local
workers: 2
