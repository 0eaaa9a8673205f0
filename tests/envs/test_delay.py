"""The delay ledger (every due vehicle's time loss + insertion delay), by hand and against SUMO's tripinfo."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import pytest

from merge_rl.envs import metrics_dict
from merge_rl.envs.delay import DelayLedger, scheduled_departures
from merge_rl.envs.summary import episode_summary
from merge_rl.policies import make_rule_policy


def test_waiting_vehicles_accrue_delay_until_inserted_then_their_time_loss_counts():
    ledger = DelayLedger({"a": 0.0, "b": 1.0, "c": 5.0})
    ledger.advance(2.0)
    ledger.insert("a", 0.5)  # 0.5 s late
    assert ledger.due == 2 and ledger.waiting == 1  # b is due and waiting, c not due yet
    assert ledger.step(2.0) == pytest.approx(0.5 + 1.0)  # a's insertion delay, b waiting 1 s
    ledger.read_time_loss("a", 0.25)
    ledger.advance(4.0)
    ledger.insert("b", 3.0)  # waited 2 s in all
    assert ledger.step(4.0) == pytest.approx(0.25 + 1.0)  # a lost 0.25 s, b's wait 1 -> 2 s
    ledger.advance(6.0)
    assert ledger.total(6.0) == pytest.approx(0.5 + 0.25 + 2.0 + 1.0)  # c waits since 5 s
    assert ledger.per_vehicle(6.0) == pytest.approx({"a": 0.75, "b": 2.0, "c": 1.0})
    assert ledger.due == 3 and ledger.waiting == 1


@pytest.mark.parametrize("road", ["lane_drop", "lane_drop_3", "on_ramp"])
def test_the_ledger_matches_sumos_tripinfo_and_counts_every_due_vehicle(make_env, tmp_path, road):
    tripinfo = tmp_path / "tripinfo.xml"
    env = make_env(
        [f"road={road}", "env.episode_s=240", "env.demand=high", f"env.sumo_extra_args=[--tripinfo-output,{tripinfo}]"]
    )
    env.set_seed(3)
    r = env.rollout(10**6, make_rule_policy("always_merge"), break_when_any_done=True)
    ledger, now = env.episode.delay, env.session.time
    ours = ledger.per_vehicle(now)
    summary = episode_summary(r["next", "metrics"], 240.0)
    m = metrics_dict(r["next", "metrics"])
    env.close()  # SUMO writes the tripinfo of the arrived vehicles
    trips = {
        t.get("id"): float(t.get("timeLoss")) + float(t.get("departDelay"))
        for t in ET.parse(tripinfo).getroot().iter("tripinfo")
    }
    assert len(trips) > 50
    diffs = [trips[v] - ours[v] for v in trips]
    # the ledger reads each vehicle's time loss once per decision step: an arrival's last interval is missing
    assert all(-0.011 <= d <= env.config.action_interval_s + 0.011 for d in diffs), (
        min(diffs),
        max(diffs),
    )  # tripinfo: 2 decimals
    assert sum(diffs) / len(diffs) < 0.5
    # every vehicle due by the horizon is counted, those still on the road or waiting included
    assert m["due"].sum().item() == ledger.due == len(ours) > len(trips)
    assert summary["mean_delay_s"] == pytest.approx(ledger.total(now) / ledger.due, rel=1e-4)


def test_scheduled_departures_read_the_route_file(tmp_path):
    f = tmp_path / "r.rou.xml"
    f.write_text('<routes><vehicle id="x" depart="1.5"/><vehicle id="y" depart="triggered"/></routes>')
    assert scheduled_departures(f) == {"x": 1.5}
