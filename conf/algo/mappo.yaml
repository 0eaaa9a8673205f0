# Ablation: TorchRL's MAPPOLoss with a centralised attention critic per agent.
defaults:
  - mappo_schema
  - _self_
