# @package drivers
# SUMO's Krauss model with its defaults (accel 2.6 m/s^2, decel 4.5 m/s^2, tau 1 s, sigma 0.5): the
# human-driven vehicles of every earlier run. Its queue discharges nearly as fast as the flow held
# before breakdown (a capacity drop of ~2 % on lane_drop: docs/results/drivers.md).
name: krauss
car_follow_model: Krauss
params: {}
