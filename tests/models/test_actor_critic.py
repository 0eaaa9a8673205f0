"""Actor and MA-POCA critic: masking, permutation, b_i == V alone, counterfactual baseline."""

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from merge_rl.models import ModelSizes, make_actor, make_critic, make_value_module
from merge_rl.models.critic import POCACritic

E, F, N, K, H = 3, 4, 5, 6, 16


def make_td(batch=(4,), n=N, n_active=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    mask = torch.zeros(*batch, n, dtype=torch.bool)
    mask[..., :n_active] = True
    return TensorDict(
        {
            "agents": TensorDict(
                {
                    "ego": torch.randn(*batch, n, E, generator=g),
                    "neighbours": torch.randn(*batch, n, K, F, generator=g),
                    "neighbour_mask": torch.rand(*batch, n, K, generator=g) > 0.5,
                    "mask": mask,
                    "action_mask": torch.stack([torch.ones_like(mask), mask], -1),
                    "action": torch.randint(0, 2, (*batch, n), generator=g),
                },
                batch_size=(*batch, n),
            )
        },
        batch_size=batch,
    )


def scramble_inactive(td, seed=1):
    """Replace everything in inactive slots (and masked neighbours) by garbage."""
    g = torch.Generator().manual_seed(seed)
    td = td.clone()
    a = td["agents"]
    inactive = ~a["mask"]
    a["ego"][inactive] = 1e3 * torch.randn(a["ego"][inactive].shape, generator=g)
    a["neighbours"][inactive] = -1e3 * torch.rand(a["neighbours"][inactive].shape, generator=g)
    a["neighbour_mask"][inactive] = True
    a["action"][inactive] = 1 - a["action"][inactive]
    hidden_nb = ~a["neighbour_mask"] & a["mask"].unsqueeze(-1)
    a["neighbours"][hidden_nb] = 77.0
    return td


@pytest.fixture(scope="module", params=[None, 8], ids=["neighbours_at_hidden", "narrow_neighbours"])
def nets(request):
    """Every property below holds with the neighbour attention as wide as the rest or narrower."""
    torch.manual_seed(0)
    return (
        make_actor(ModelSizes(E, F, hidden=H, heads=4, neighbour_hidden=request.param)),
        make_critic(ModelSizes(E, F, hidden=H, heads=4, neighbour_hidden=request.param)),
    )


def test_neighbour_hidden_sets_the_width_of_every_neighbour_attention():
    from merge_rl.composition import compose
    from merge_rl.envs import MergeEnv
    from merge_rl.objectives import build_learner

    for algo in ("poca", "mappo", "ippo"):
        cfg = compose([f"algo={algo}", "model.hidden=32", "model.neighbour_hidden=8"])
        actor, loss = build_learner(cfg, MergeEnv(cfg.env))
        nets = [actor, loss.critic_network]
        encoders = [m for net in nets for m in net.modules() if type(m).__name__ == "ObservationEncoder"]
        assert len(encoders) == (3 if algo == "poca" else 2)  # the actor's and the critic's
        for enc in encoders:
            assert enc.neighbours.qkv.weight.shape == (3 * 8, 8)
            assert enc.out[0].weight.shape == (32, 32 + 8)


def test_actor_writes_keys_and_greedy_is_argmax(nets):
    actor, _ = nets
    td = actor(make_td())
    assert td["agents", "logits"].shape == (4, N, 2)
    assert td["agents", "action"].dtype == torch.int64 and td["agents", "action"].shape == (4, N)
    legal = td["agents", "action_mask"]
    masked_logits = td["agents", "logits"].masked_fill(~legal, float("-inf"))
    lp = torch.distributions.Categorical(logits=masked_logits).log_prob(td["agents", "action"])
    torch.testing.assert_close(td["agents", "action_log_prob"], lp)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        td = actor(make_td())
    assert torch.equal(td["agents", "action"], masked_logits.argmax(-1))


def test_actor_samples_by_default(nets):
    actor, _ = nets
    td = make_td(batch=(200,))
    td["agents", "mask"][:] = False  # zero logits: a fair coin where both actions are legal
    td["agents", "action_mask"][:] = True
    actions = actor(td)["agents", "action"].float()
    assert 0.4 < actions.mean() < 0.6


def test_illegal_actions_are_never_taken_and_single_choices_have_zero_entropy(nets):
    """A merged AV (only "keep" legal) always keeps, with log-probability 0 and entropy 0."""
    actor, _ = nets
    td = make_td(batch=(50,), n_active=N)
    td["agents", "action_mask"][..., :2, 1] = False  # slots 0, 1: only keep is legal
    out = actor(td)
    assert (out["agents", "action"][..., :2] == 0).all()
    assert (out["agents", "action_log_prob"][..., :2] == 0).all()
    ent = actor.get_dist(out).entropy()
    assert (ent[..., :2] == 0).all() and (ent[..., 2:] > 0).all()
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        td["agents", "ego"][..., :2, :] = 50.0  # whatever the logits say
        assert (actor(td)["agents", "action"][..., :2] == 0).all()


def test_inactive_slots_and_hidden_neighbours_change_nothing_active(nets):
    actor, critic = nets
    td = make_td()
    with set_exploration_type(ExplorationType.DETERMINISTIC):  # same actions in both
        clean, dirty = critic(actor(td.clone())), critic(actor(scramble_inactive(td)))
    m = td["agents", "mask"]
    torch.testing.assert_close(dirty["agents", "logits"][m], clean["agents", "logits"][m])
    torch.testing.assert_close(dirty["state_value"], clean["state_value"])
    torch.testing.assert_close(dirty["agents", "baseline"], clean["agents", "baseline"])
    assert torch.all(clean["agents", "baseline"][~m] == 0)
    # the critic alone, with garbage actions left in the inactive slots
    clean, dirty = critic(td.clone()), critic(scramble_inactive(td))
    torch.testing.assert_close(dirty["state_value"], clean["state_value"])
    torch.testing.assert_close(dirty["agents", "baseline"], clean["agents", "baseline"])


def test_extra_padding_slots_do_not_change_actor_logits(nets):
    actor, _ = nets
    small = make_td(n=3, n_active=3)
    big = make_td(n=N, n_active=3)
    big["agents"][..., :3] = small["agents"]
    torch.testing.assert_close(actor(big)["agents", "logits"][:, :3], actor(small)["agents", "logits"])


def test_permuting_slots_permutes_outputs(nets):
    actor, critic = nets
    td = make_td(n_active=4)
    perm = torch.tensor([4, 2, 0, 3, 1])
    td_p = td.clone()
    td_p["agents"] = td["agents"][:, perm]
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        out, out_p = critic(actor(td)), critic(actor(td_p))
    torch.testing.assert_close(out_p["agents", "logits"], out["agents", "logits"][:, perm])
    torch.testing.assert_close(out_p["state_value"], out["state_value"])
    torch.testing.assert_close(out_p["agents", "baseline"], out["agents", "baseline"][:, perm])


def test_single_agent_baseline_equals_value(nets):
    _, critic = nets
    td = scramble_inactive(make_td(n_active=1))
    td["agents"] = td["agents"][:, torch.tensor([3, 1, 0, 2, 4])]  # the agent sits in slot 2
    out = critic(td)
    torch.testing.assert_close(out["agents", "baseline"][:, 2], out["state_value"], rtol=0, atol=1e-6)


def test_baseline_depends_on_others_actions_not_own(nets):
    _, critic = nets
    td = make_td(n_active=3)
    b = critic(td.clone())["agents", "baseline"]
    own = td.clone()
    own["agents", "action"][:, 0] = 1 - own["agents", "action"][:, 0]
    b_own = critic(own)["agents", "baseline"]
    torch.testing.assert_close(b_own[:, 0], b[:, 0])  # agent 0's own action is marginalised out
    assert not torch.allclose(b_own[:, 1:3], b[:, 1:3])  # the others see agent 0's action


def test_value_module_shares_parameters_and_matches(nets):
    _, critic = nets
    value = make_value_module(critic)
    assert set(map(id, value.parameters())) == set(map(id, critic.parameters()))
    td = make_td()
    torch.testing.assert_close(value(td.clone())["state_value"], critic(td)["state_value"])


def test_empty_zone_has_one_learned_value_zero_baselines_and_finite_grads(nets):
    """No absorbing zero: V of an empty zone is the head's output on an empty set, one learned
    number for every empty state (AVs keep arriving and earning reward after it)."""
    actor, critic = nets
    td = make_td(n_active=0)
    out = critic(actor(td))
    v = out["state_value"]
    assert torch.allclose(v, v[:1].expand_as(v)) and v.abs().sum() > 0
    assert torch.equal(out["agents", "baseline"], torch.zeros(4, N, 1))
    critic.zero_grad()
    (out["state_value"].sum() + out["agents", "baseline"].sum() + out["agents", "logits"].sum()).backward()
    params = [*actor.parameters(), *critic.parameters()]
    assert all(torch.isfinite(p.grad).all() for p in params if p.grad is not None)


def test_works_with_time_and_env_batch_dims(nets):
    actor, critic = nets
    out = critic(actor(make_td(batch=(2, 3))))
    assert out["state_value"].shape == (2, 3, 1) and out["agents", "baseline"].shape == (2, 3, N, 1)


def test_bucketed_critic_equals_one_call(nets):
    """Rows sorted by agent count and computed in buckets give the one-call outputs and gradients."""
    actor, critic = nets
    td = make_td(batch=(40,), n_active=N)
    g = torch.Generator().manual_seed(3)
    td["agents", "mask"] = torch.rand(40, N, generator=g) > torch.rand(40, 1, generator=g)  # 0..N agents
    module = critic.module
    td = actor(td)  # one sample of actions for both
    outs, grads = [], []
    for bucket in (None, 7):
        module.bucket_rows = bucket
        critic.zero_grad()
        out = critic(td.clone())
        (out["state_value"].sum() + out["agents", "baseline"].pow(2).sum()).backward()
        outs.append((out["state_value"], out["agents", "baseline"]))
        grads.append([p.grad.clone() for p in critic.parameters() if p.grad is not None])
    module.bucket_rows = POCACritic.bucket_rows
    for a, b in zip(*outs):
        torch.testing.assert_close(a, b)
    for a, b in zip(*grads):
        torch.testing.assert_close(a, b)


def test_initial_action_logits_start_the_actor_near_the_prior():
    torch.manual_seed(0)
    prior = torch.tensor([0.0, 1.5, -2.5, -2.5])
    actor = make_actor(ModelSizes(E, F, hidden=H, heads=4, n_actions=4), initial_logits=prior.tolist())
    td = make_td(batch=(8,), n_active=N)
    td["agents", "action_mask"] = torch.ones(8, N, 4, dtype=torch.bool)
    with torch.no_grad():
        logits = actor(td)["agents", "logits"]
    probs = logits.softmax(-1)
    assert (probs - prior.softmax(-1)).abs().max() < 0.05  # every state near the prior's distribution
    default = make_actor(ModelSizes(E, F, hidden=H, heads=4, n_actions=4))
    assert default.module[0].module.head[-1].bias.abs().max() < 1.0  # PyTorch's own init otherwise


def test_the_initial_output_scale_sets_how_far_states_start_from_the_prior():
    sizes, prior = ModelSizes(E, F, hidden=H, heads=4, n_actions=4), [0.0, 1.5, -2.5, -2.5]
    heads = []
    for scale in (None, 0.01, 1.0):
        torch.manual_seed(0)
        kwargs = {} if scale is None else {"output_scale": scale}
        heads.append(make_actor(sizes, initial_logits=prior, **kwargs).module[0].module.head[-1])
    torch.manual_seed(0)
    plain = make_actor(sizes).module[0].module.head[-1]
    torch.testing.assert_close(heads[0].weight, heads[1].weight, rtol=0, atol=0)  # 0.01 is the default
    torch.testing.assert_close(heads[1].weight, plain.weight * 0.01)
    torch.testing.assert_close(heads[2].weight, plain.weight)  # 1: PyTorch's init, the prior as bias only
    assert heads[2].bias.tolist() == prior


@pytest.mark.parametrize("batch", [(), (40,)])
def test_rollout_logits_equal_the_forward(nets, batch):
    """The collectors' path (every active agent attends, no packing) gives the loss's logits,
    agents that see no neighbour included."""
    net = nets[0].module[0].module
    a = make_td(batch=batch, seed=6)["agents"]
    a["neighbour_mask"][..., 1, :] = False  # one agent sees nobody
    args = [a[k] for k in ("ego", "neighbours", "neighbour_mask", "mask")]
    with torch.no_grad():
        torch.testing.assert_close(net.rollout_logits(*args), net(*args), rtol=0, atol=1e-6)
