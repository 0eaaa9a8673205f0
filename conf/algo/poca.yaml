# MA-POCA (Cohen et al. 2021): attention critic V(s) + counterfactual baseline b_i.
defaults:
  - poca_schema
  - _self_

# the counterfactual sets recomputed in the backward instead of saved: the same loss and gradients,
# less memory, a slower minibatch (docs/throughput.md, "Scaling with the number of agents")
checkpoint_counterfactual: false
