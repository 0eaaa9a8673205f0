# @package _global_
# Irshayyid & Chen: two-lane approach whose right lane ends after 300 m, local observation of
# neighbours within 8 m, reward w1*R_s + w2*R_c with no collision term. The paper does not give
# w1, w2, d, the speed limit or the flows; those keep our documented defaults.
road:
  preset: lane_drop
  approach_length_m: 300.0
env:
  neighbour_range_m: 8.0
  reward:
    collision_penalty: 0.0
