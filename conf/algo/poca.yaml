# MA-POCA (Cohen et al. 2021): attention critic V(s) + counterfactual baseline b_i.
name: poca
