"""The lean rollout policy draws what the ProbabilisticActor draws, from the same parameters."""

import pytest
import torch
from tensordict.nn import TensorDictModule
from torchrl.envs.utils import ExplorationType, set_exploration_type

from merge_rl.models import SamplingPolicy, make_actor, rollout_policy
from tests.models.test_actor_critic import E, F, H, make_td


def _draw(policy, td, seed):
    torch.manual_seed(seed)
    out = policy(td.clone())
    return out["agents", "action"], out["agents", "action_log_prob"]


@pytest.mark.parametrize("batch", [(), (3,), (2, 3)])
@pytest.mark.parametrize("n_actions", [2, 4])
def test_same_actions_and_log_probs_as_the_actor(batch, n_actions):
    torch.manual_seed(0)
    actor = make_actor(E, F, hidden=H, heads=4, n_actions=n_actions)
    lean = rollout_policy(actor)
    assert isinstance(lean, SamplingPolicy)
    td = make_td(batch=batch, seed=3)
    legal = torch.rand(*td["agents", "mask"].shape, n_actions, generator=torch.Generator().manual_seed(5)) < 0.6
    legal[..., 0] = True  # keep-lane is always legal
    td["agents", "action_mask"] = legal
    for seed in range(5):
        with torch.no_grad():
            want_a, want_lp = _draw(actor, td, seed)
        got_a, got_lp = _draw(lean, td, seed)
        assert torch.equal(got_a, want_a)
        # the rollout net's logits equal the actor's to float rounding (no packing of small sets)
        torch.testing.assert_close(got_lp, want_lp, rtol=0, atol=1e-6)
        assert legal.gather(-1, got_a.unsqueeze(-1)).all()
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        want_a, want_lp = _draw(actor, td, 0)
        got_a, got_lp = _draw(lean, td, 0)
    assert torch.equal(got_a, want_a)
    torch.testing.assert_close(got_lp, want_lp, rtol=0, atol=1e-6)


def test_shares_the_actors_parameters():
    actor = make_actor(E, F, hidden=H, heads=4)
    lean = rollout_policy(actor)
    ours = dict(lean.named_parameters())
    assert len(ours) == len(list(actor.parameters()))
    assert all(any(p is q for q in actor.parameters()) for p in ours.values())
    with torch.no_grad():  # a learner step moves the rollout policy with it
        actor.module[0].module.head[-1].bias.copy_(torch.tensor([-50.0, 50.0]))
    td = make_td(seed=1)
    got, _ = _draw(lean, td, 0)
    legal = td["agents", "action_mask"][..., 1]
    assert torch.equal(got.bool(), legal)  # merge wherever it is legal


def test_other_policies_pass_through():
    other = TensorDictModule(torch.nn.Linear(3, 2), in_keys=[("agents", "ego")], out_keys=[("agents", "logits")])
    assert rollout_policy(other) is other


def test_a_step_without_choices_skips_the_net():
    """Where no agent has two legal actions the only legal action is taken, log-probability 0,
    as the actor's draw gives, without running the net or drawing from torch's random stream."""
    actor = make_actor(E, F, hidden=H, heads=4, n_actions=4)
    lean = rollout_policy(actor)
    td = make_td(batch=(3,), seed=2)
    legal = torch.zeros(*td["agents", "mask"].shape, 4, dtype=torch.bool)
    legal[..., 0] = True
    td["agents", "action_mask"] = legal
    with torch.no_grad():
        want_a, want_lp = _draw(actor, td, 0)
    calls, rollout_logits = [], lean.net.rollout_logits
    lean.net.rollout_logits = lambda *args: calls.append(1) or rollout_logits(*args)
    torch.manual_seed(0)
    state = torch.get_rng_state()
    out = lean(td.clone())
    assert not calls and torch.equal(torch.get_rng_state(), state)
    assert torch.equal(out["agents", "action"], want_a) and torch.equal(out["agents", "action_log_prob"], want_lp)
    assert out["agents", "action_log_prob"].dtype == want_lp.dtype
    td["agents", "action_mask"][1, 0, 2] = True  # one agent with a choice: the net runs
    lean(td.clone())
    assert calls
