"""The lean rollout policy draws what the ProbabilisticActor draws, from the same parameters."""

import pickle

import pytest
import torch
from tensordict.nn import TensorDictModule
from torchrl.envs.utils import ExplorationType, exploration_type, set_exploration_type

from merge_rl.models import ACTOR_IN_KEYS, ModelSizes, SamplingPolicy, make_actor, rollout_policy
from merge_rl.models.actor import ACTION_MASK_KEY
from tests.models.test_actor_critic import E, F, H, make_td

SIZES = ModelSizes(E, F, hidden=H, heads=4)


def _draw(policy, td, seed):
    torch.manual_seed(seed)
    out = policy(td.clone())
    return out["agents", "action"], out["agents", "action_log_prob"]


@pytest.mark.parametrize("batch", [(), (3,), (2, 3)])
@pytest.mark.parametrize("n_actions", [2, 4])
def test_same_actions_and_log_probs_as_the_actor(batch, n_actions):
    torch.manual_seed(0)
    actor = make_actor(ModelSizes(E, F, hidden=H, heads=4, n_actions=n_actions))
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
    actor = make_actor(SIZES)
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
    actor = make_actor(ModelSizes(E, F, hidden=H, heads=4, n_actions=4))
    lean = rollout_policy(actor)
    td = make_td(batch=(3,), seed=2)
    legal = torch.zeros(*td["agents", "mask"].shape, 4, dtype=torch.bool)
    legal[..., 0] = True
    td["agents", "action_mask"] = legal
    with torch.no_grad():
        want_a, want_lp = _draw(actor, td, 0)
    calls, twin = [], lean._twin()
    logits = twin.logits
    twin.logits = lambda *args: calls.append(1) or logits(*args)
    torch.manual_seed(0)
    state = torch.get_rng_state()
    out = lean(td.clone())
    assert not calls and torch.equal(torch.get_rng_state(), state)
    assert torch.equal(out["agents", "action"], want_a) and torch.equal(out["agents", "action_log_prob"], want_lp)
    assert out["agents", "action_log_prob"].dtype == want_lp.dtype
    td["agents", "action_mask"][1, 0, 2] = True  # one agent with a choice: the net runs
    lean(td.clone())
    assert calls


def _every_slot_draw(net, td):
    """The rollout draw over every slot: the net on all active slots (``rollout_logits``), the
    masked softmax of all slots, ``torch.multinomial`` over all of them and the log-probability as
    a cross-entropy; nothing drawn where no slot has a choice. What :class:`SamplingPolicy` must
    reproduce while running the net on the slots with a choice only."""
    agents = td["agents"]
    legal = agents[ACTION_MASK_KEY[1]]
    if not (legal.sum(-1) > 1).any():
        return legal.long().argmax(-1), torch.zeros(legal.shape[:-1])
    logits = net.rollout_logits(*(agents[key[1]] for key in ACTOR_IN_KEYS)).masked_fill(~legal, float("-inf"))
    logits = logits - logits.logsumexp(-1, keepdim=True)
    probs = logits.softmax(-1)
    if exploration_type() in (ExplorationType.DETERMINISTIC, ExplorationType.MODE):
        action = probs.argmax(-1)
    else:
        action = torch.multinomial(probs.reshape(-1, probs.shape[-1]), 1, True).T.reshape(probs.shape[:-1])
    by_class = logits.permute(0, -1, *range(1, logits.ndim - 1)) if logits.ndim > 2 else logits
    log_prob = -torch.nn.functional.cross_entropy(by_class, action, reduction="none")
    return action, torch.where(log_prob.isfinite(), log_prob, float("-inf"))


@pytest.mark.parametrize("n_actions", [2, 4])
def test_a_run_of_steps_draws_what_the_every_slot_draw_draws(n_actions):
    """Steps with and without choices, varying agent counts, one random stream: the same action
    at every step, the same log-probabilities to float rounding, and the stream left where the
    every-slot draw leaves it (so every later step of a run draws the same too)."""
    torch.manual_seed(0)
    actor = make_actor(ModelSizes(E, F, hidden=H, heads=4, n_actions=n_actions))
    lean, net = rollout_policy(actor), actor.module[0].module
    g = torch.Generator().manual_seed(11)
    steps = []
    for i in range(40):
        td = make_td(batch=(2,) if i % 3 == 0 else (), n_active=int(torch.randint(0, 7, (), generator=g)), seed=i)
        legal = torch.rand(*td["agents", "mask"].shape, n_actions, generator=g) < 0.4
        legal &= td["agents", "mask"].unsqueeze(-1) | (torch.rand(legal.shape[:-1], generator=g) < 0.1).unsqueeze(-1)
        legal[..., 0] = True
        td["agents", "action_mask"] = legal
        steps.append(td)
    assert any((s["agents", "action_mask"].sum(-1) > 1).any() for s in steps)
    assert any(not (s["agents", "action_mask"].sum(-1) > 1).any() for s in steps)
    for exploration in (ExplorationType.RANDOM, ExplorationType.DETERMINISTIC):
        torch.manual_seed(5)
        with set_exploration_type(exploration), torch.no_grad():
            want = [_every_slot_draw(net, s) for s in steps]
        want_state = torch.get_rng_state()
        torch.manual_seed(5)
        with set_exploration_type(exploration):
            got = [lean(s.clone()) for s in steps]
        assert torch.equal(torch.get_rng_state(), want_state)
        for (want_a, want_lp), out in zip(want, got):
            assert torch.equal(out["agents", "action"], want_a)
            torch.testing.assert_close(out["agents", "action_log_prob"], want_lp, rtol=0, atol=1e-6)


def test_the_numpy_net_follows_the_parameters_and_is_not_pickled():
    """The numpy twin reads the parameters by reference (a learner step moves it), takes them
    again when a parameter is replaced, computes the net's own logits (to float rounding) for any
    number of rows, and stays out of the pickled policy (each worker process takes its own)."""
    torch.manual_seed(0)
    actor = make_actor(SIZES)
    lean, net = rollout_policy(actor), actor.module[0].module
    td = make_td(batch=(3,), n_active=5, seed=4)
    merge_legal = td["agents", "action_mask"][..., 1]
    a = td["agents"]
    a["neighbour_mask"][0, 0] = False  # a row that sees no neighbour pools to zeros
    for rows in (2, 1, 5, 9):
        args = (
            a["ego"].flatten(0, 1)[:rows],
            a["neighbours"].flatten(0, 1)[:rows],
            a["neighbour_mask"].flatten(0, 1)[:rows],
        )
        with torch.no_grad():
            torch.testing.assert_close(lean.decide(*args), net.decide(*args), rtol=0, atol=1e-6)
    with torch.no_grad():
        net.head[-1].bias.copy_(torch.tensor([-50.0, 50.0]))
    got, _ = _draw(lean, td, 0)
    assert torch.equal(got.bool(), merge_legal)  # merge wherever it is legal
    net.head[-1].bias = torch.nn.Parameter(torch.tensor([50.0, -50.0]))
    got, _ = _draw(lean, td, 0)
    assert not got.any()  # keep everywhere
    copy = pickle.loads(pickle.dumps(lean))
    assert lean.__dict__["_numpy"] is not None and copy.__dict__["_numpy"] is None
    assert torch.equal(_draw(copy, td, 3)[0], _draw(lean, td, 3)[0])
