# @package road
# The paper's road: a two-lane approach whose right lane ends after approach_length_m, then one lane.
preset: lane_drop
approach_length_m: 300.0
downstream_length_m: 500.0
