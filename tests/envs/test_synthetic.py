"""SyntheticMergeEnv: specs, varying agent count, per-agent done and slot reuse, the reward rule."""
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from merge_rl.envs.synthetic import SyntheticMergeEnv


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
