# Ablation: TorchRL's IPPOLoss with an independent critic on each agent's own observation.
defaults:
  - ippo_schema
  - _self_
