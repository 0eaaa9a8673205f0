#!/usr/bin/env bash
# The five-lane example motorway (docs/examples/motorway/) at 9,000 veh/h: every rule of both action
# sets and each shipped policy sampling, seeds 1000-1001, 300 s; rows in experiments/results/safety/five_lane_9000/.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
M=24500112,24500113-AddedOnRampEdge,24500113,24500114-AddedOffRampEdge
RAMP=119257908,119257909,24500113-AddedOnRampEdge,24500113,24500114-AddedOffRampEdge,24500114
ROAD=(road.net_file=docs/examples/motorway/motorway.net.xml "road.route_shares=[0.7,0.1,0.1,0.1]"
      "road.routes=[[$M,24500114],[$M,4711000],[119257906,$RAMP],[119257907,$RAMP]]")
COMMON=("${ROAD[@]}" env.max_agents=64 "demand=[high]" env.demand_levels_vph.high=9000 "seeds=[1000,1001]" workers=2)
OUT=experiments/results/safety/five_lane_9000
$PY -m merge_rl.evaluate "${COMMON[@]}" "policies=[trained_sampled,lc2013,always_merge,zipper,gap_acceptance,keep_lane,random]" out_dir=$OUT/default
$PY -m merge_rl.evaluate "${COMMON[@]}" scenario=cooperative "policies=[trained_sampled,lc2013,always_merge,zipper,gap_acceptance,courtesy,keep_lane,random]" out_dir=$OUT/cooperative
for p in cooperative_mappo cooperative_ippo; do
  $PY -m merge_rl.evaluate "${COMMON[@]}" scenario=cooperative "policies=[trained_sampled]" checkpoint=pretrained/$p out_dir=$OUT/$p
done
