# @package road
# A one-lane on-ramp onto a two-lane motorway: the ramp continues as an acceleration lane of
# accel_length_m that ends; a main-lane vehicle can move over to open the right lane.
preset: on_ramp
approach_length_m: 300.0
ramp_length_m: 200.0
accel_length_m: 200.0
downstream_length_m: 500.0
