# @package env
# Cooperative merging: every AV acts, a lane intent (keep / merge) times a longitudinal
# intent (cruise / ease off), and sees the leader and follower in the own and the adjacent lane within
# 100 m. Team reward: the delay of every due vehicle (HDVs and vehicles waiting to be inserted
# included), emergency brakes and collisions; the paper's R_s and R_c are off.
# Demand levels at 0.8x / 1.0x / 1.2x of the merge's discharge capacity, 2,521 +- 39 veh/h measured
# downstream of a standing queue with LC2013 drivers (experiments/bottleneck_capacity.py).
actions: cooperative
observation: leader_follower
neighbour_range_m: 100.0
max_neighbours: 4
av_share: 0.6
max_agents: 48
demand: high
demand_levels_vph:
  low: 2020.0
  medium: 2520.0
  high: 3030.0
reward:
  w_speed: 0.0
  w_merge: 0.0
  w_delay: 0.1
  w_discharge: 0.0
  emergency_brake_penalty: 1.0
  collision_penalty: 1.0
