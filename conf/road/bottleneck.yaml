# @package road
# Flow's BottleneckNetwork: four lanes over approach_length_m, a zipper junction to two lanes over
# middle_length_m, another to one lane over downstream_length_m; lane i feeds lane i // 2; 23 m/s.
# Every lane but the left one merges, so env.right_lane_share=0.75 spreads the inflow evenly.
preset: bottleneck
approach_length_m: 550.0
middle_length_m: 280.0
downstream_length_m: 155.0
speed_mps: 23.0
