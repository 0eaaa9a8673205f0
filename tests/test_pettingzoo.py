"""The PettingZoo view (merge_rl.pettingzoo): PettingZoo's own API and seed tests, TorchRL's
wrapper and RLlib on top of it, and the same rewards as the TorchRL env, agent by agent."""

from __future__ import annotations

import warnings

import pytest
import torch

pytest.importorskip("pettingzoo")

from pettingzoo.test import parallel_api_test, parallel_seed_test  # noqa: E402

import merge_rl  # noqa: E402
from merge_rl.pettingzoo import parallel_env, torchrl_env  # noqa: E402

SHORT = ["env.episode_s=60"]
CONFIGS = {
    "default": SHORT,
    "cooperative": ["scenario=cooperative", *SHORT],
    "on_ramp": ["road=on_ramp", *SHORT],
}
# possible_agents is a superset (every id an episode could hold), so PettingZoo's API test notes at
# the end of each episode that some of them never came; any other warning of the test is a failure
SUPERSET_WARNING = "No agents present but not all possible_agents are terminated or truncated"


@pytest.fixture
def views():
    """Factory ``views(overrides, **kwargs)`` of PettingZoo views, closed when the test ends
    (libsumo runs one simulation per process)."""
    made = []

    def _make(overrides, **kwargs):
        env = parallel_env(overrides, **kwargs)
        made.append(env)
        return env

    yield _make
    for env in made:
        env.close()


def _merge_when_legal(obs: dict) -> dict:
    return {agent: int(o["action_mask"][1]) for agent, o in obs.items()}


@pytest.mark.parametrize("name", list(CONFIGS))
def test_parallel_api_test_passes(views, name):
    env = views(CONFIGS[name])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        parallel_api_test(env, num_cycles=200)  # more cycles than decision steps: whole episodes
    from_test = {str(w.message) for w in caught if "pettingzoo" in w.filename}
    assert from_test <= {SUPERSET_WARNING}


@pytest.mark.parametrize("name", list(CONFIGS))
def test_parallel_seed_test_passes(name):
    # two live envs at once: SUMO over TraCI (libsumo holds one simulation per process)
    parallel_seed_test(lambda: parallel_env([*CONFIGS[name], "env.backend=traci"]), num_cycles=100)


@pytest.mark.parametrize(("name", "n_actions"), [("default", 2), ("cooperative", 4), ("on_ramp", 2)])
def test_spaces_follow_the_env(views, name, n_actions):
    env = views(CONFIGS[name])
    spec = env.env.observation_spec["agents"]
    obs, _ = env.reset(seed=2)
    steps = 0
    while env.agents and steps < 15:
        for agent, o in obs.items():
            space = env.observation_space(agent)
            assert space.contains(o), agent
            assert o["ego"].shape == tuple(spec["ego"].shape[1:])
            assert o["neighbours"].shape == tuple(spec["neighbours"].shape[1:])
            assert env.action_space(agent).n == n_actions
            assert o["action_mask"].dtype.name == "int8" and o["action_mask"][0] == 1  # keep: always legal
        obs, *_ = env.step(_merge_when_legal(obs))
        steps += 1
    assert steps > 0


def _torchrl_slot_rewards(overrides, seed):
    """Per decision step with an acting AV: ``{vehicle id: reward}`` of the TorchRL env's slots,
    merging whenever legal."""
    env = merge_rl.make_env(overrides)
    try:
        env.set_seed(seed)
        td = env.reset()
        steps = []
        while True:
            acting = env.slots.occupied()  # (slot, vehicle) of the AVs acting at this step
            td.set(("agents", "action"), td.get(("agents", "action_mask"))[:, 1].long())
            nxt = env.step(td).get("next")
            reward = nxt.get(("agents", "reward")).view(-1).tolist()
            if acting:
                steps.append({v: reward[s] for s, v in acting})
            if nxt["done"]:
                return steps
            td = nxt
    finally:
        env.close()


@pytest.mark.parametrize("seed", [3, 5, 11])
def test_agents_come_and_go_with_the_slot_rewards(views, seed):
    expected = _torchrl_slot_rewards(SHORT, seed)
    env = views(SHORT)
    obs, _ = env.reset(seed=seed)
    at_reset = set(env.agents)
    steps, gone, joined_later, ended_early = [], set(), set(), set()
    while env.agents:
        acting = list(env.agents)
        obs, rewards, terminations, truncations, infos = env.step(_merge_when_legal(obs))
        steps.append({agent: rewards[agent] for agent in acting})
        assert not gone & set(env.agents) and not gone & set(obs), "an agent came back"
        joined_later |= set(env.agents) - set(acting)
        ended = {a for a in terminations if terminations[a] or truncations[a]}
        assert not ended & set(env.agents)
        if env.agents:
            ended_early |= {a for a in ended if terminations[a]}
        gone |= ended
        assert {a: infos[a]["sim_time"] for a in infos} == dict.fromkeys(infos, infos[acting[0]]["sim_time"])
    assert all(truncations[a] for a in truncations), "the horizon truncates every live agent"
    assert joined_later - at_reset and ended_early, "agents join and leave mid-episode"
    assert steps == expected


# every agent: a merge request each step (ignored where illegal) / keep lane and ease off
@pytest.mark.parametrize(("name", "action"), [("default", 1), ("cooperative", 2)])
def test_torchrl_wrapper_sums_the_same_rewards(name, action):
    seed, overrides = 5, CONFIGS[name]

    def constant(td):
        return td.set(("agents", "action"), torch.full_like(td.get(("agents", "mask")), action, dtype=torch.long))

    wrapped = torchrl_env(overrides)
    try:
        start = wrapped.reset(seed=seed)
        rollout = wrapped.rollout(500, policy=constant, auto_reset=False, tensordict=start)
    finally:
        wrapped.close()
    assert rollout["next", "done"][-1].item() and rollout["next", "agents", "mask"].any()
    env = merge_rl.make_env(overrides)
    try:
        env.set_seed(seed)
        reference = env.rollout(500, policy=constant)
    finally:
        env.close()
    assert reference["next", "done"][-1].item()
    total = rollout["next", "agents", "reward"].sum().item()
    assert total == pytest.approx(reference["next", "agents", "reward"].sum().item(), rel=1e-5, abs=1e-6)
    assert total != 0.0


def test_actions_checked_and_defaulted(views):
    env = views(SHORT)
    with pytest.raises(RuntimeError, match="reset"):
        env.step({})
    with pytest.raises(ValueError, match="render_mode"):
        parallel_env(SHORT, render_mode="rgb_array")
    with pytest.raises(ValueError, match="unknown agent"):
        env.action_space("hdv.3")

    def first_rewards(make_actions):
        obs, _ = env.reset(seed=7)
        out = []
        for _ in range(6):
            obs, rewards, *_ = env.step(make_actions(env.agents))
            out.append(rewards)
        return out

    absent = next(a for a in env.possible_agents if a not in env.agents)
    keep = first_rewards(lambda live: {a: 0 for a in live})
    # no action: keep; an action for a possible agent that is not live: ignored
    assert first_rewards(lambda live: {absent: 1} if absent not in live else {}) == keep
    env.reset(seed=7)
    with pytest.raises(ValueError, match="unknown agent"):
        env.step({"av.x": 0})
    with pytest.raises(ValueError, match="outside Discrete"):
        env.step({env.agents[0]: 2})


@pytest.mark.slow
@pytest.mark.distributed
def test_rllib_ppo_trains_on_the_view():
    pytest.importorskip("ray.rllib")
    import ray
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.connectors.env_to_module import FlattenObservations
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv
    from ray.tune.registry import register_env

    class EveryAgent(ParallelPettingZooEnv):
        """RLlib's wrapper keeps the spaces of the agents present at its first reset only, so an
        AV that joins later has none (a KeyError in FlattenObservations): take possible_agents'."""

        def __init__(self, env):
            super().__init__(env)
            self.possible_agents = list(env.possible_agents)
            self.observation_spaces = {a: env.observation_space(a) for a in self.possible_agents}
            self.action_spaces = {a: env.action_space(a) for a in self.possible_agents}

    register_env("merge_rl_pettingzoo", lambda _: EveryAgent(parallel_env(SHORT)))
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        config = (
            PPOConfig()
            .environment("merge_rl_pettingzoo")
            .multi_agent(policies={"av"}, policy_mapping_fn=lambda agent_id, episode, **kw: "av")
            .env_runners(
                num_env_runners=0,  # sampled in this process: one SUMO
                rollout_fragment_length=64,
                env_to_module_connector=lambda env, spaces, device: FlattenObservations(multi_agent=True),
            )
            .training(train_batch_size_per_learner=64, minibatch_size=32, num_epochs=1)
            .rl_module(model_config=DefaultModelConfig(fcnet_hiddens=[32]))
        )
        algo = config.build_algo()
        try:
            results = [algo.train() for _ in range(2)]
        finally:
            algo.stop()
    finally:
        ray.shutdown()
    assert results[-1]["env_runners"]["num_env_steps_sampled_lifetime"] >= 128
    assert results[-1]["learners"]["av"]["num_module_steps_trained_lifetime"] > 0
