# Ablation: TorchRL's MAPPOLoss with a centralised attention critic per agent.
name: mappo
