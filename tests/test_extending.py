"""Each extension point takes one registration (docs/extending.md): a toy of each, registered here
in the test file, runs end to end on SUMO: a rule, a reward term, an observation, a road preset,
an action set."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict.nn import TensorDictModule

import merge_rl
from merge_rl.composition import compose
from merge_rl.envs import observation as observations
from merge_rl.envs import reward
from merge_rl.evaluation.evaluate import evaluate
from merge_rl.observation_registry import EGO_DISTANCE, EGO_MERGED, EGO_SPEED
from merge_rl.policies import RULES, register
from merge_rl.policies.rules import BOTH_SETS, act


class LateMerge(torch.nn.Module):
    """Merge only in the last ``fraction`` of the approach."""

    def __init__(self, fraction: float) -> None:
        super().__init__()
        self.fraction = fraction

    def forward(self, ego: torch.Tensor) -> torch.Tensor:
        return act(BOTH_SETS, (ego[..., EGO_DISTANCE] <= self.fraction) & (ego[..., EGO_MERGED] < 0.5))


@pytest.fixture
def toy_rule():
    register(
        "toy_late_merge",
        lambda params, env, seed: TensorDictModule(
            LateMerge(30.0 / env.road_model.approach_length_m),
            in_keys=[("agents", "ego")],
            out_keys=[("agents", "action")],
        ),
    )
    yield "toy_late_merge"
    RULES.pop("toy_late_merge")


def test_a_registered_rule_is_an_evaluation_policy(toy_rule, tmp_path):
    rows = evaluate(
        [
            f"policies=[{toy_rule},always_merge]",
            "seeds=[1000]",
            "demand=[high]",
            "env.episode_s=90",
            f"out_dir={tmp_path}",
        ]
    )
    late, always = rows
    assert late["policy"] == toy_rule and late["vehicles_arrived"] > 20 and late["merge_success_rate"] > 0.9
    assert late != {**always, "policy": toy_rule}  # it drives differently from merging at once


@pytest.fixture
def toy_term():
    # every agent that still has to merge: 1 per step (an agent-scoped term)
    reward.register_term(
        "toy_unmerged", lambda ctx: (~np.asarray(ctx.view.merged, bool)).astype(float), scope=reward.AGENT
    )
    yield "toy_unmerged"
    reward.REGISTERED.pop("toy_unmerged")


def test_a_registered_reward_term_adds_its_weight_times_its_value(toy_term):
    from merge_rl.envs.merge_env import metrics_dict
    from merge_rl.policies import make_rule_policy

    runs = []
    for weight in (0.0, 2.5):
        env = merge_rl.make_env([f"+env.reward.weights.{toy_term}={weight}", "env.episode_s=60", "env.demand=high"])
        try:
            env.set_seed(4)
            r = env.rollout(40, make_rule_policy("keep_lane"), break_when_any_done=False)
            runs.append((r, metrics_dict(r["next", "metrics"])))
        finally:
            env.close()
    (r0, m0), (r1, m1) = runs
    assert torch.equal(r0["agents", "mask"], r1["agents", "mask"])  # the same traffic: the reward does not steer
    diff = (r1["next", "agents", "reward"] - r0["next", "agents", "reward"]).squeeze(-1)
    assert torch.allclose(diff.sum(-1), m1[f"reward_{toy_term}"], atol=1e-3)
    assert m1[f"reward_{toy_term}"].sum() > 10 and m0[f"reward_{toy_term}"].sum() == 0
    assert ((diff == 0) | torch.isclose(diff, torch.tensor(2.5))).all()  # 2.5 for an unmerged agent, else 0


@pytest.fixture
def toy_observation():
    def blind(x, speed, lane, is_av, agents, p, with_gaps=False, **road):
        """The paper's ego features, no neighbours at all."""
        view = observations.local_view(x, speed, lane, is_av, agents, p, with_gaps, **road)
        view.neighbour_mask[:] = False
        view.neighbours[:] = 0.0
        return view

    observations.register_observation("toy_blind", blind)
    yield "toy_blind"
    observations.OBSERVATIONS.pop("toy_blind")


def test_a_registered_observation_is_what_the_env_emits(toy_observation):
    from merge_rl.policies import make_rule_policy

    env = merge_rl.make_env([f"env.observation={toy_observation}", "env.episode_s=60", "env.demand=high"])
    try:
        env.set_seed(2)
        r = env.rollout(30, make_rule_policy("always_merge"), break_when_any_done=False)
    finally:
        env.close()
    mask = r["agents", "mask"]
    assert mask.sum() > 20 and not r["agents", "neighbour_mask"].any()
    assert (r["agents", "ego"][mask][:, EGO_SPEED] > 0).all()  # the ego features are still there


def test_a_road_preset_is_one_yaml(tmp_path):
    """A yaml in a config folder of the user's, found through Hydra's search path."""
    from merge_rl.scenario.network import build_plain, on_ramp_xml

    net = build_plain(on_ramp_xml(accel_length_m=150.0), "toy_ramp")
    (tmp_path / "road").mkdir()
    (tmp_path / "road" / "toy_ramp.yaml").write_text(
        "# @package road\n"
        f"net_file: {net}\n"
        "routes: [[motorway, accel, downstream], [ramp, accel, downstream]]\n"
        "route_shares: [0.75, 0.25]\n"
    )
    cfg = compose([f"hydra.searchpath=[file://{tmp_path}]", "road=toy_ramp", "env.episode_s=60"])
    road = cfg.env.road_model
    assert road.route_shares == pytest.approx((0.75, 0.25)) and road.lanes["accel_0"].kind == "ends"
    from merge_rl.envs import MergeEnv
    from merge_rl.envs.merge_env import metrics_dict
    from merge_rl.policies import make_rule_policy

    env = MergeEnv(cfg.env)
    try:
        env.set_seed(0)
        m = metrics_dict(env.rollout(40, make_rule_policy("always_merge"))["next", "metrics"])
    finally:
        env.close()
    assert m["departed"].sum() > 20 and m["merges"].sum() > 0


@pytest.fixture
def toy_actions():
    from merge_rl import actions

    # no lane change at all: keep lane, or keep it and ease off
    actions.register_action_set(
        "toy_keep_or_ease", (actions.Action("keep"), actions.Action("ease_off", longitudinal=actions.EASE_OFF))
    )
    yield "toy_keep_or_ease"
    actions.ACTION_SETS.pop("toy_keep_or_ease")


def test_a_registered_action_set_is_what_the_env_takes(toy_actions):
    import dataclasses

    from merge_rl.envs import MergeEnv

    cfg = compose(["env.episode_s=60", "env.demand=high"])
    env = MergeEnv(dataclasses.replace(cfg.env, actions=toy_actions))

    def constant(action):
        def policy(td):
            td["agents", "action"] = torch.full(td["agents", "mask"].shape, action, dtype=torch.long)
            return td

        return policy

    runs = []
    try:
        assert env.action_spec["agents", "action"].space.n == 2 and env.actions == ("keep", "ease_off")
        for action in (0, 1):  # keep / ease off, every AV, every step
            env.set_seed(3)
            runs.append(env.rollout(30, constant(action), break_when_any_done=False))
    finally:
        env.close()
    for r in runs:
        mask, legal, ego = r["agents", "mask"], r["agents", "action_mask"], r["agents", "ego"]
        assert mask.sum() > 20 and legal[..., 0].all() and (legal[..., 1] == mask).all()  # both: always legal
        both = mask & r["next", "agents", "mask"]
        merged_now = r["next", "agents", "ego"][..., EGO_MERGED] > 0.5
        assert not (both & (ego[..., EGO_MERGED] < 0.5) & merged_now).any()  # no lane change is ever requested
    keep, ease = (r["agents", "ego"][r["agents", "mask"]][:, EGO_SPEED].mean() for r in runs)
    assert ease < keep  # easing off slows the AVs down
