"""POCA's counterfactual baselines only for the agents with a choice: the reference is the critic that
computes every active agent's baseline. For the decisions, the baselines, the targets, every loss
term and every gradient are the same; agents with one legal action get no counterfactual set."""

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule

from merge_rl.models import ModelSizes, make_actor, make_critic
from merge_rl.models.actor import ACTOR_IN_KEYS
from merge_rl.models.attention import EntityAttention
from merge_rl.models.critic import POCACritic
from merge_rl.objectives import POCALoss
from merge_rl.objectives.poca import decision_mask

E, F, K, H, N = 3, 4, 5, 16, 6
SIZES = ModelSizes(E, F, hidden=H, heads=4)


def batch(steps=40, seed=0) -> TensorDict:
    """A trajectory whose agents often have one legal action (merged: keep only), as on the road."""
    g = torch.Generator().manual_seed(seed)

    def obs():
        mask = torch.rand(steps, N, generator=g) > 0.35
        mask[:3] = True
        mask[3] = False
        chooses = mask & (torch.rand(steps, N, generator=g) < 0.3)
        chooses[0] = False  # a step where nobody chooses
        return {
            "ego": torch.randn(steps, N, E, generator=g),
            "neighbours": torch.randn(steps, N, K, F, generator=g),
            "neighbour_mask": torch.rand(steps, N, K, generator=g) > 0.5,
            "mask": mask,
            "action_mask": torch.stack([torch.ones_like(mask), chooses], -1),
        }

    nxt = obs()
    nxt.update(reward=torch.randn(steps, N, 1, generator=g), done=torch.rand(steps, N, 1, generator=g) > 0.8)
    z = torch.zeros(steps, 1, dtype=torch.bool)
    z[-1] = True
    return TensorDict(
        {
            "agents": TensorDict(obs(), (steps, N)),
            "next": TensorDict(
                {
                    "agents": TensorDict(nxt, (steps, N)),
                    "done": z,
                    "terminated": z.clone(),
                    "truncated": torch.zeros_like(z),
                },
                [steps],
            ),
        },
        [steps],
    )


def every_baseline(critic: TensorDictModule) -> TensorDictModule:
    """The reference: the same critic module (same parameters) without the legal actions as input,
    so that it computes the baseline of every active agent."""
    keys = [*ACTOR_IN_KEYS, ("agents", "action")]
    return TensorDictModule(critic.module, in_keys=keys, out_keys=list(critic.out_keys))


def test_counterfactual_sets_on_request_equal_the_full_rows():
    torch.manual_seed(1)
    att = EntityAttention(6, H, 4)
    g = torch.Generator().manual_seed(2)
    x_own, x_other = torch.randn(2, 9, 5, 6, generator=g)
    mask = torch.rand(9, 5, generator=g) > 0.3
    mask[0] = False
    sets = mask & (torch.rand(9, 5, generator=g) > 0.5)
    own, other = att.project(x_own, mask), att.project(x_other, mask)
    full = att.attend_counterfactual(own, other, mask)
    asked = att.attend_counterfactual(own, other, mask, sets=sets)
    torch.testing.assert_close(asked, full[sets])
    one = mask.clone()
    one[:, 1:] = False  # sets of one entity
    torch.testing.assert_close(
        att.attend_counterfactual(own, other, one, sets=one), att.attend_counterfactual(own, other, one)[one]
    )


def test_critic_computes_baselines_of_the_choosing_agents_only(monkeypatch):
    torch.manual_seed(0)
    critic = POCACritic(SIZES)
    td = batch()
    a = td["agents"]
    action = torch.randint(0, 2, (td.shape[0], N))
    chooses = a["mask"] & (a["action_mask"].sum(-1) > 1)
    asked = []
    original = critic.agents.attend_counterfactual

    def spy(own, other, mask, sets=None):
        asked.append(int(mask.sum()) if sets is None else int(sets.sum()))
        return original(own, other, mask, sets)

    monkeypatch.setattr(critic.agents, "attend_counterfactual", spy)
    inputs = (a["ego"], a["neighbours"], a["neighbour_mask"], a["mask"], action)
    v_ref, b_ref = critic(*inputs)
    assert sum(asked) == int(a["mask"].sum())
    asked.clear()
    v, b = critic(*inputs, a["action_mask"])
    assert sum(asked) == int(chooses.sum()) < int(a["mask"].sum())
    torch.testing.assert_close(v, v_ref)
    torch.testing.assert_close(b[chooses], b_ref[chooses])
    assert (b[~chooses] == 0).all()

    w = torch.randn_like(b)  # gradients of the choosing agents' baselines (and V): the same
    ref = torch.autograd.grad((b_ref * w)[chooses].sum() + v_ref.sum(), list(critic.parameters()), allow_unused=True)
    new = torch.autograd.grad((b * w)[chooses].sum() + v.sum(), list(critic.parameters()), allow_unused=True)
    for r, n in zip(ref, new):
        if r is None:
            assert n is None or (n == 0).all()
        else:
            torch.testing.assert_close(n, r)


@pytest.mark.parametrize("normalize_advantage", [True, False])
def test_loss_and_gradients_for_the_decisions_equal_the_every_baseline_reference(normalize_advantage):
    torch.manual_seed(0)
    actor, critic = make_actor(SIZES), make_critic(SIZES)
    kw = {"normalize_advantage": normalize_advantage, "clip_value": 0.5}
    loss = POCALoss(actor, critic, **kw)
    reference = POCALoss(actor, every_baseline(critic), **kw)
    td = batch()
    with torch.no_grad():
        actor(td)
    decisions = decision_mask(td)
    assert 0 < int(decisions.sum()) < int(td["agents", "mask"].sum())
    ours, ref = loss.compute_targets(td.clone()), reference.compute_targets(td.clone())
    for key in [("agents", "value_target"), ("agents", "advantage"), "state_value", "empty_value_target"]:
        torch.testing.assert_close(ours[key], ref[key])
    torch.testing.assert_close(ours["agents", "baseline"][decisions], ref["agents", "baseline"][decisions])
    with torch.no_grad():  # the policy moved a little: ratios and clipping are exercised too
        for p in actor.parameters():
            p.add_(0.05 * torch.randn_like(p))

    def run(module, targets):
        module.zero_grad()
        out = module(targets)
        sum(out[k] for k in POCALoss.LOSS_TERMS).backward()
        return out, {n: p.grad.clone() for n, p in module.named_parameters() if p.grad is not None}

    out, g = run(loss, ours)
    out_ref, g_ref = run(reference, ref)
    for key in out_ref.keys():
        torch.testing.assert_close(out[key], out_ref[key], msg=key)
    assert g.keys() == g_ref.keys() and g
    for name in g_ref:
        torch.testing.assert_close(g[name], g_ref[name], msg=name)


def test_a_batch_where_nobody_chooses_has_zero_baselines_and_finite_gradients():
    torch.manual_seed(0)
    critic = POCACritic(SIZES)
    a = batch()["agents"]
    a["action_mask"][..., 1] = False  # every agent has one legal action
    v, b = critic(
        a["ego"], a["neighbours"], a["neighbour_mask"], a["mask"], torch.zeros_like(a["mask"]).long(), a["action_mask"]
    )
    assert (b == 0).all() and torch.isfinite(v).all()
    (v.sum() + b.sum()).backward()
    assert all(p.grad is None or torch.isfinite(p.grad).all() for p in critic.parameters())


def test_the_baselines_run_on_the_steps_with_a_choosing_agent_only(monkeypatch):
    """The observation-action encoder sees the agents of the steps where some agent chooses, and
    every counterfactual call holds only such steps; with nobody choosing, its parameters still get
    gradients (zeros), as in the every-step computation, so that the optimiser treats them alike."""
    torch.manual_seed(0)
    critic = POCACritic(SIZES)
    a = batch()["agents"]
    chooses = a["mask"] & (a["action_mask"].sum(-1) > 1)
    deciding = chooses.any(-1)
    assert 0 < int(deciding.sum()) < len(deciding)
    encoded, calls = [], []
    encode, counterfactual = critic.obs_action_encoder.rows, critic.agents.attend_counterfactual
    monkeypatch.setattr(
        critic.obs_action_encoder, "rows", lambda ego, *rest: encoded.append(len(ego)) or encode(ego, *rest)
    )
    monkeypatch.setattr(
        critic.agents,
        "attend_counterfactual",
        lambda own, other, mask, sets=None: calls.append(sets) or counterfactual(own, other, mask, sets),
    )
    action = torch.randint(0, 2, (a.shape[0], N))
    critic(a["ego"], a["neighbours"], a["neighbour_mask"], a["mask"], action, a["action_mask"])
    assert encoded == [int(a["mask"][deciding].sum())]
    assert all(bool(sets.any(-1).all()) for sets in calls) and sum(len(sets) for sets in calls) == int(deciding.sum())

    a["action_mask"][..., 1] = False  # nobody chooses
    v, b = critic(a["ego"], a["neighbours"], a["neighbour_mask"], a["mask"], action, a["action_mask"])
    (v.sum() + b.sum()).backward()
    grads = [p.grad for p in critic.obs_action_encoder.parameters()]
    assert all(g is not None and (g == 0).all() for g in grads)


def saved_bytes(fn) -> int:
    """Bytes of the distinct storages autograd saves for the backward while ``fn()`` runs."""
    seen = {}

    def pack(t):
        seen[t.untyped_storage().data_ptr()] = t.untyped_storage().nbytes()
        return t

    with torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
        out = fn()
    return out, sum(seen.values())


@pytest.mark.parametrize("everyone_chooses", [False, True])
def test_checkpointed_counterfactual_sets_give_the_same_loss_and_gradients_saving_less(everyone_chooses):
    """``algo.checkpoint_counterfactual``: the sets run again in the backward instead of saving their
    pair terms; every loss term and every gradient is the same, and less is saved for the backward."""
    from merge_rl.composition import compose
    from merge_rl.envs.synthetic import SyntheticMergeEnv
    from merge_rl.objectives import build_learner

    assert compose([]).algo.checkpoint_counterfactual is False  # off by default
    torch.manual_seed(0)
    actor, critic = make_actor(SIZES), make_critic(SIZES)
    loss = POCALoss(actor, critic, clip_value=0.5)
    td = batch(steps=30, seed=4)
    if everyone_chooses:  # every active agent's set
        td["agents", "action_mask"][:] = True
    with torch.no_grad():
        actor(td)
    targets = loss.compute_targets(td.clone())
    with torch.no_grad():
        for p in actor.parameters():
            p.add_(0.05 * torch.randn_like(p))

    def run(checkpointed):
        critic.module.checkpoint_sets = checkpointed
        loss.zero_grad()
        out, saved = saved_bytes(lambda: loss(targets.clone()))
        sum(out[k] for k in POCALoss.LOSS_TERMS).backward()
        return out, {n: p.grad.clone() for n, p in loss.named_parameters() if p.grad is not None}, saved

    out, grads, saved = run(False)
    out_c, grads_c, saved_c = run(True)
    assert saved_c < saved
    for key in out.keys():
        torch.testing.assert_close(out_c[key], out[key], rtol=0, atol=1e-6, msg=key)
    assert grads.keys() == grads_c.keys() and grads
    for name in grads:
        torch.testing.assert_close(grads_c[name], grads[name], rtol=0, atol=1e-6, msg=name)

    cfg = compose(["algo.checkpoint_counterfactual=true", "model.hidden=16", "model.heads=2"])
    assert build_learner(cfg, SyntheticMergeEnv(2, 4))[1].critic_network.module.checkpoint_sets
