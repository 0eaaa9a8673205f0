# @package drivers
# Krauss with a gentler acceleration (2.2 m/s^2 instead of SUMO's 2.6), everything else SUMO's
# defaults: vehicles pull away from a queue more slowly, so the merge's queue discharges ~8 % below
# the flow it held before breakdown (lane_drop), within the field's 6-10 % (docs/results/drivers.md).
name: krauss_calibrated
car_follow_model: Krauss
params:
  accel: 2.2
