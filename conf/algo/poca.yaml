# MA-POCA (Cohen et al. 2021): attention critic V(s) + counterfactual baseline b_i.
defaults:
  - poca_schema
  - _self_
