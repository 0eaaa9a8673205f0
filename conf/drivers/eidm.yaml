# @package drivers
# SUMO's Extended IDM (Salles et al., 2020) with its defaults: smooth accelerations and a slower pull
# away from a queue than Krauss, so the merge's queue discharges ~10 % below the flow held before
# breakdown on lane_drop (the top of the field's 6-10 %; docs/results/drivers.md).
name: eidm
car_follow_model: EIDM
params: {}
