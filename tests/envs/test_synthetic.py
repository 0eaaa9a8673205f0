"""SyntheticMergeEnv: specs, varying agent count, per-agent done and slot reuse, the reward rule."""

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from merge_rl.envs.synthetic import SyntheticCreditEnv, SyntheticMergeEnv


def random_rollout(env, steps=64, seed=0):
    env.set_seed(seed)
    return env.rollout(steps, break_when_any_done=False)


def test_check_env_specs_and_dims_are_constructor_args():
    env = SyntheticMergeEnv(4, 5, ego_dim=3, neighbour_dim=4, horizon=10)
    check_env_specs(env)
    obs = env.observation_spec["agents"]
    assert obs["ego"].shape == (4, 5, 3) and obs["neighbours"].shape == (4, 5, 4, 4)


def test_agent_count_varies_and_leavers_are_masked_next_step():
    r = random_rollout(SyntheticMergeEnv(8, 6, horizon=16))
    n = r["agents", "mask"].sum(-1)
    assert len(n.unique()) >= 3  # the number of active slots changes over time
    done = r["next", "agents", "done"].squeeze(-1)
    assert done.any()
    assert not (done & ~r["agents", "mask"]).any()  # only acting agents leave
    assert not (done & r["next", "agents", "mask"]).any()  # a leaver's slot is empty next step
    root_done = r["next", "done"].squeeze(-1)
    assert (done.any(-1) & ~root_done).any()  # agents leave while the episode goes on
    # the horizon is a truncation, never a termination
    assert r["next", "truncated"].any() and not r["next", "terminated"].any()
    assert torch.equal(root_done, r["next", "truncated"].squeeze(-1))


def test_slots_are_reused_after_one_empty_step():
    r = random_rollout(SyntheticMergeEnv(8, 6, horizon=64, arrival_prob=0.9))
    done = r["next", "agents", "done"].squeeze(-1)[:, :-2]  # [B, T-2, N]
    mask = r["agents", "mask"]
    # a slot freed at step t is empty at t+1 (no newcomer in the leaver's last transition) ...
    assert not (done & mask[:, 1:-1]).any()
    # ... and taken again by a new agent from t+2 on (with arrival_prob 0.9, often right away)
    assert (done & mask[:, 2:]).any()


def test_reward_is_one_iff_exactly_one_present_agent_goes():
    env = SyntheticMergeEnv(1, 4, arrival_prob=1.0)  # every slot filled at reset
    td = env.reset()
    assert td["agents", "mask"].all()
    for go, expected, leaves in [([0, 0, 0, 0], 0.0, 0), ([1, 1, 0, 0], 0.0, 0), ([0, 0, 1, 0], 1.0, 1)]:
        td["agents", "action"] = torch.tensor([go])
        out = env.step(td)["next"]
        assert torch.equal(out["agents", "reward"].flatten(), torch.full((4,), expected))
        assert int(out["agents", "done"].sum()) == leaves
        td = TensorDict({"agents": out["agents"].exclude("reward", "done", "terminated")}, [1])
    assert not td["agents", "mask"][0, 2]  # the agent that merged left its slot


@pytest.mark.parametrize("penalty, rule", [(1.0, "fifo"), (0.0, "ticket")])
def test_known_optimum_and_random_play(penalty, rule):
    env = SyntheticMergeEnv(64, 6, timeout_penalty=penalty)
    td = env.reset()
    totals = {}
    for name in (rule, "random"):
        rewards, busy = [], []
        for _ in range(64):
            a = td["agents"]
            rel_u, rel_wait = a["neighbours"][..., 0], a["neighbours"][..., 1]
            if name == "ticket":  # go iff every present neighbour has a lower ticket
                action = ((rel_u < 0) | ~a["neighbour_mask"]).all(-1) & a["mask"]
            elif name == "fifo":  # go iff no present neighbour waited longer (ties: ticket)
                ahead = (rel_wait > 1e-6) | ((rel_wait.abs() <= 1e-6) & (rel_u > 0))
                action = ~(ahead & a["neighbour_mask"]).any(-1) & a["mask"]
            else:
                action = torch.randint(0, 2, a["mask"].shape).bool()
            td["agents", "action"] = action.long()
            td = env.step(td)
            m = td["agents", "mask"]
            rewards.append(td["next", "agents", "reward"].squeeze(-1).masked_fill(~m, 0).amax(-1))
            busy.append(m.any(-1))
            td = env.step_mdp(td)
            if td["done"].any():
                td = env.reset()
        r, b = torch.stack(rewards), torch.stack(busy)
        totals[name] = float(r[b].mean())
    assert totals[rule] == 1.0
    assert totals["random"] < 0.5


# ---------------------------------------------------------------- SyntheticCreditEnv
def play(env, policy, steps=64, seed=0):
    """Team reward of each busy step (>= 1 present agent) and the masks, under ``policy(agents)``."""
    env.set_seed(seed)
    td = env.reset()
    team, masks, dones = [], [], []
    for _ in range(steps):
        a = td["agents"]
        td["agents", "action"] = (policy(a) & a["mask"]).long()
        td = env.step(td)
        m, r = td["agents", "mask"], td["next", "agents", "reward"].squeeze(-1)
        assert torch.equal(r, torch.where(m, r.amax(-1, keepdim=True), 0.0))  # one shared team reward
        team.append(r.amax(-1)[m.any(-1)])
        masks.append(m)
        dones.append(td["next", "agents", "done"].squeeze(-1))
        td = env.step_mdp(td)
        if td["done"].any():
            td = env.reset()
    return torch.cat(team), torch.stack(masks, 1), torch.stack(dones, 1)


def optimal(a):
    return a["ego"][..., 0] > 0.5  # go iff my gap is open


def test_credit_env_specs_and_neighbours():
    env = SyntheticCreditEnv(4, 8, ego_dim=3, neighbour_dim=2, n_neighbours=3)
    check_env_specs(env)
    obs = env.observation_spec["agents"]
    assert obs["ego"].shape == (4, 8, 3) and obs["neighbours"].shape == (4, 8, 3, 2)
    env = SyntheticCreditEnv(2, 5, arrival_prob=1.0, n_neighbours=2)
    a = env.reset()["agents"]
    # slot i sees slots i+1, i+2 (cyclically, in slot order): relative features f_j - f_i
    assert torch.allclose(a["neighbours"][:, 0, :, 0], a["ego"][:, 1:3, 0] - a["ego"][:, :1, 0])
    assert torch.allclose(a["neighbours"][:, 4, :, 0], a["ego"][:, :2, 0] - a["ego"][:, 4:, 0])
    with pytest.raises(ValueError):
        SyntheticCreditEnv(2, 5, n_neighbours=5)
    # the first game keeps all N - 1 neighbours by default and accepts a smaller K too
    assert SyntheticMergeEnv(2, 5, n_neighbours=2).observation_spec["agents", "neighbours"].shape == (2, 5, 2, 2)


def test_credit_reward_is_the_fraction_of_correct_agents():
    env = SyntheticCreditEnv(1, 4, arrival_prob=1.0, leave_prob=0.0)
    td = env.reset()
    assert td["agents", "mask"].all()
    open_ = td["agents", "ego"][0, :, 0] > 0.5
    go = open_.clone()
    go[:3] = ~go[:3]  # three wrong, one right
    td["agents", "action"] = go.long().unsqueeze(0)
    out = env.step(td)["next"]
    assert torch.allclose(out["agents", "reward"].flatten(), torch.full((4,), 0.25))
    assert not out["agents", "done"].any() and out["agents", "mask"].all()  # leave_prob 0: all stay
    assert not torch.equal(out["agents", "ego"][0, :, 0], td["agents", "ego"][0, :, 0])  # fresh gaps


def test_credit_known_optimum_and_gap_blind_play():
    env = SyntheticCreditEnv(64, 16)
    best, _, _ = play(env, optimal)
    assert bool((best == 1.0).all())  # the derived optimum: exactly 1.0 every busy step
    rand, _, _ = play(env, lambda a: torch.rand(a["mask"].shape) < 0.5)
    always, _, _ = play(env, lambda a: torch.ones_like(a["mask"]))
    assert abs(float(rand.mean()) - 0.5) < 0.01 and abs(float(always.mean()) - 0.5) < 0.01
    worst, _, _ = play(env, lambda a: ~optimal(a))
    assert bool((worst == 0.0).all())


def test_credit_arrivals_and_departures_do_not_depend_on_actions():
    env = SyntheticCreditEnv(16, 16, horizon=64, arrival_prob=0.5, leave_prob=0.1)  # one episode
    _, m1, d1 = play(env, optimal, seed=3)  # m: who acts at t, d: who leaves after acting at t
    _, m2, d2 = play(env, lambda a: torch.zeros_like(a["mask"]), seed=3)
    assert torch.equal(m1, m2) and torch.equal(d1, d2)  # so the optimum is per-step greedy
    n = m1.sum(-1)
    assert len(n.unique()) >= 5 and 8 < float(n.float().mean()) < 15  # many agents, a varying number
    assert not (d1 & ~m1).any()  # only acting agents leave ...
    assert abs(float(d1.sum() / m1.sum()) - 0.1) < 0.01  # ... each with prob leave_prob per step
    assert not (d1[:, :-1] & m1[:, 1:]).any()  # a leaver's slot is empty in the next step ...
    assert (d1[:, :-2] & m1[:, 2:]).any()  # ... and taken again by newcomers later
