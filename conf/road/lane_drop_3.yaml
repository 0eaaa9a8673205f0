# @package road
# A three-lane motorway whose right lane ends after approach_length_m, then two lanes: a vehicle in
# the middle lane can move over to open a gap for the merger.
preset: lane_drop_3
approach_length_m: 300.0
downstream_length_m: 500.0
