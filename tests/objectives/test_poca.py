"""POCALoss: TD(lambda) targets against hand computations, masking, PPO terms, gradients."""

import math

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn

from merge_rl.models import ModelSizes, make_actor, make_critic
from merge_rl.objectives import POCALoss

E, F, K, H = 3, 4, 5, 16
SIZES = ModelSizes(E, F, hidden=H, heads=4)


class _Pass(nn.Module):
    def forward(self, *xs):
        return xs if len(xs) > 1 else xs[0]


def stub_loss(**kw):
    """POCALoss whose V reads root ``"v"`` and whose b reads ``("agents","b")``."""
    critic = TensorDictModule(_Pass(), ["v", ("agents", "b")], ["state_value", ("agents", "baseline")])
    value = TensorDictModule(_Pass(), ["v"], ["state_value"])
    kw = {"gamma": 0.9, "lmbda": 0.5, "group_reward": "sum", "normalize_advantage": False, **kw}
    return POCALoss(make_actor(SIZES), critic, value, **kw)


def stub_td(mask, reward, agent_done, next_v, root_done=None, root_term=None, root_trunc=None, b=None):
    mask = torch.tensor(mask, dtype=torch.bool)
    batch, n = mask.shape[:-1], mask.shape[-1]
    false = torch.zeros(*batch, 1, dtype=torch.bool)
    as_bool = lambda x: false.clone() if x is None else torch.tensor(x).reshape(*batch, 1)  # noqa: E731
    b = torch.zeros(*batch, n, 1) if b is None else torch.tensor(b).reshape(*batch, n, 1)
    return TensorDict(
        {
            "v": torch.full((*batch, 1), -7.0),  # V(s_t) does not enter G
            "agents": TensorDict({"mask": mask, "b": b}, (*batch, n)),
            "next": TensorDict(
                {
                    "v": torch.tensor(next_v).reshape(*batch, 1),
                    "agents": TensorDict(
                        {
                            "reward": torch.tensor(reward).reshape(*batch, n, 1),
                            "done": torch.tensor(agent_done).reshape(*batch, n, 1),
                        },
                        (*batch, n),
                    ),
                    "done": as_bool(root_done),
                    "terminated": as_bool(root_term),
                    "truncated": as_bool(root_trunc),
                },
                batch,
            ),
        },
        batch,
    )


def test_targets_leaver_bootstraps_from_group_and_reused_slot_does_not():
    # slot 0: vehicle A at t=0,1 leaves at t=1; slot empty at t=2 (garbage reward 100);
    # vehicle C reuses it at t=3,4. Slot 1: vehicle B for the whole batch. gamma=.9, lambda=.5,
    # summed group reward r = [3, 1.5, -1, 2, 2], V(s_{t+1}) = [10, 20, 30, 40, 50].
    td = stub_td(
        mask=[[1, 1], [1, 1], [0, 1], [1, 1], [1, 1]],
        reward=[[1.0, 2.0], [0.5, 1.0], [100.0, -1.0], [2.0, 0.0], [1.0, 1.0]],
        agent_done=[[False, False], [True, False], [True, False], [False, False], [False, False]],
        next_v=[10.0, 20.0, 30.0, 40.0, 50.0],
    )
    G = stub_loss().compute_targets(td)["agents", "value_target"].squeeze(-1)
    # B: G4 = 2 + .9*50 = 47; G3 = 2 + .9*(.5*40 + .5*47) = 41.15;
    #    G2 = -1 + .9*(.5*30 + .5*41.15) = 31.0175; G1 = 1.5 + .9*(.5*20 + .5*31.0175) = 24.457875;
    #    G0 = 3 + .9*(.5*10 + .5*24.457875) = 18.50604375.
    # A: G1 = 1.5 + .9*20 = 19.5 (left: bootstrap from the group's V, not from C's return);
    #    G0 = 3 + .9*(.5*10 + .5*19.5) = 16.275. C: same as B at t=3,4. Empty slot: 0.
    expected = torch.tensor([[16.275, 18.50604375], [19.5, 24.457875], [0.0, 31.0175], [41.15, 41.15], [47.0, 47.0]])
    torch.testing.assert_close(G, expected)
    torch.testing.assert_close(td["agents", "advantage"].squeeze(-1), expected)  # b = 0
    assert torch.equal(td["state_value"], torch.full((5, 1), -7.0))


def test_zone_empties_and_refills_no_absorbing_zero():
    # slot 0: vehicle A at t=0 leaves at t=0, the zone is empty at t=1, vehicle C arrives at t=2
    # and stays. V(s_{t+1}) = [6, 8, 10]: V(s_1) = 6 is the learned value of the empty zone.
    # gamma=.9, lambda=.5, summed group reward r = [1, 0, 2].
    td = stub_td(
        mask=[[1], [0], [1]],
        reward=[[1.0], [50.0], [2.0]],
        agent_done=[[True], [False], [False]],
        next_v=[6.0, 8.0, 10.0],
    )
    loss = stub_loss()
    loss.compute_targets(td)
    G = td["agents", "value_target"].flatten()
    # A leaves into an empty zone and bootstraps from its value: G0 = 1 + .9*6 = 6.4, not 1
    # C: G2 = 2 + .9*10 = 11. The empty step has no agent target (0)...
    torch.testing.assert_close(G, torch.tensor([6.4, 0.0, 11.0]))
    # ... but V(empty) gets the group's TD(lambda) target (reward 0 while empty):
    # E2 = 2 + .9*10 = 11; E1 = 0 + .9*(.5*8 + .5*11) = 8.55; E0 = 1 + .9*(.5*6 + .5*8.55) = 7.5475
    torch.testing.assert_close(td["empty_value_target"].flatten(), torch.tensor([7.5475, 8.55, 11.0]))


def test_value_loss_trains_the_empty_zone_value():
    """V regresses on the active agents' G and, at empty steps, on the empty-zone target."""
    torch.manual_seed(0)
    actor, critic = make_actor(SIZES), make_critic(SIZES)
    loss = POCALoss(actor, critic)
    td = traj(batch=(6,))
    td["agents", "mask"][2] = False  # an empty step
    td["agents", "action_mask"][2, :, 1] = False
    with torch.no_grad():
        actor(td)
    loss.compute_targets(td)
    out = loss(td)
    V = loss.critic_network(td.clone())["state_value"]
    m = td["agents", "mask"].unsqueeze(-1)
    G = td["agents", "value_target"]
    per_slot = torch.where(m, (G - V.unsqueeze(-2)) ** 2, 0).sum()
    per_empty = (td["empty_value_target"][2] - V[2]) ** 2
    torch.testing.assert_close(out["loss_value"], ((per_slot + per_empty) / (m.sum() + 1)).squeeze())


def test_reward_scale_scales_the_targets_and_own_plus_mean_adds_own_reward():
    kw = dict(
        mask=[[1, 1], [1, 1]],
        reward=[[1.0, 3.0], [2.0, 0.0]],
        agent_done=[[False, False], [False, False]],
        next_v=[0.0, 0.0],
    )
    plain = stub_loss(group_reward="mean").compute_targets(stub_td(**kw))["agents", "value_target"]
    scaled = stub_loss(group_reward="mean", reward_scale=0.01).compute_targets(stub_td(**kw))
    # V' = 0: G1 = r1 = 1, G0 = 2 + .9*.5*1 = 2.45 for both slots; scaled by 0.01
    torch.testing.assert_close(plain.flatten(), torch.tensor([2.45, 2.45, 1.0, 1.0]))
    torch.testing.assert_close(scaled["agents", "value_target"], 0.01 * plain)
    own = stub_loss(group_reward="own_plus_mean").compute_targets(stub_td(**kw))["agents", "value_target"]
    # per slot r = mean + own: t0 (3, 5), t1 (3, 1); G1 = (3, 1), G0 = (3 + .45*3, 5 + .45*1)
    torch.testing.assert_close(own.flatten(), torch.tensor([4.35, 5.45, 3.0, 1.0]))


def test_single_action_decisions_add_nothing_to_policy_loss_or_entropy():
    """Merged AVs (only keep legal) stay in the critic's group but out of the policy terms."""
    torch.manual_seed(0)
    actor, critic = make_actor(SIZES), make_critic(SIZES)
    loss = POCALoss(actor, critic)
    td = traj(batch=(8,))
    single = td["agents", "mask"].clone()
    single[..., 1:] = False  # slot 0 (always active) has a single legal action
    td["agents", "action_mask"][..., 0, 1] = False
    with torch.no_grad():
        actor(td)
    loss.compute_targets(td)
    assert (td["agents", "advantage"][single] == 0).all()
    decisions = td["agents", "mask"] & ~single
    assert td["agents", "advantage"][decisions].mean().abs() < 1e-5  # standardised over decisions only

    def policy_terms(t):
        loss.zero_grad()
        out = loss(t)
        (out["loss_objective"] + out["loss_entropy"]).backward()
        g = {n: p.grad.clone() for n, p in loss.actor_network.named_parameters() if p.grad is not None}
        return out, g

    out0, g0 = policy_terms(td)
    dirty = td.clone()
    dirty["agents", "advantage"][single] = 1e3
    dirty["agents", "action_log_prob"][single] = -5.0
    out1, g1 = policy_terms(dirty)
    for key in ("loss_objective", "loss_entropy", "entropy", "approx_kl", "clip_fraction"):
        torch.testing.assert_close(out1[key], out0[key])
    for name, grad in g1.items():
        torch.testing.assert_close(grad, g0[name])
    ent = actor.get_dist(td).entropy()[decisions].mean()
    torch.testing.assert_close(out0["entropy"], ent)
    # the single-choice agents do count for the critic: their targets enter the value loss
    dirty["agents", "value_target"][single] += 10.0
    assert loss(dirty)["loss_value"] > out0["loss_value"] + 1.0


@pytest.mark.parametrize(
    "flags, expected",
    [
        # truncated at t=1: G1 = 1 + .9*20 = 19; G0 = 1 + .9*(.5*10 + .5*19) = 14.05; G2 = 1 + .9*30
        (dict(root_done=[False, True, False], root_trunc=[False, True, False]), [14.05, 19.0, 28.0]),
        # terminated at t=1: G1 = 1; G0 = 1 + .9*(.5*10 + .5*1) = 5.95
        (dict(root_done=[False, True, False], root_term=[False, True, False]), [5.95, 1.0, 28.0]),
        # no episode end: G1 = 1 + .9*(.5*20 + .5*28) = 22.6; G0 = 1 + .9*(5 + 11.3) = 15.67
        (dict(), [15.67, 22.6, 28.0]),
    ],
)
def test_targets_truncation_bootstraps_termination_does_not(flags, expected):
    td = stub_td(
        mask=[[1], [1], [1]],
        reward=[[1.0], [1.0], [1.0]],
        agent_done=[[False], [False], [False]],
        next_v=[10.0, 20.0, 30.0],
        **flags,
    )
    G = stub_loss().compute_targets(td)["agents", "value_target"].flatten()
    torch.testing.assert_close(G, torch.tensor(expected))


def test_targets_with_env_batch_dim_match_per_env():
    kw = dict(mask=[[1], [1], [1]], reward=[[1.0], [1.0], [1.0]], agent_done=[[False]] * 3, next_v=[10.0, 20.0, 30.0])
    a = stub_td(**kw, root_done=[False, True, False], root_term=[False, True, False])
    b = stub_td(**kw)
    both = stub_loss().compute_targets(torch.stack([a, b]))["agents", "value_target"]
    assert both.shape == (2, 3, 1, 1)
    torch.testing.assert_close(both.flatten(1), torch.tensor([[5.95, 1.0, 28.0], [15.67, 22.6, 28.0]]))


def test_mean_group_reward_ignores_inactive_slots():
    # one step, rewards 1 and 3 active, 50 in the empty slot: r = 2; G = 2 + .9*10 = 11
    td = stub_td(mask=[[1, 0, 1]], reward=[[1.0, 50.0, 3.0]], agent_done=[[False] * 3], next_v=[10.0])
    G = stub_loss(group_reward="mean").compute_targets(td)["agents", "value_target"].flatten()
    torch.testing.assert_close(G, torch.tensor([11.0, 0.0, 11.0]))


def test_advantage_is_return_minus_baseline_standardised_over_active_slots():
    # G = 11 for both active slots; b = (10, 99, 13): raw A = (1, -2) -> standardised (1, -1)
    kw = dict(
        mask=[[1, 0, 1]], reward=[[1.0, 50.0, 3.0]], agent_done=[[False] * 3], next_v=[10.0], b=[10.0, 99.0, 13.0]
    )
    raw = stub_loss(group_reward="mean").compute_targets(stub_td(**kw))["agents", "advantage"]
    torch.testing.assert_close(raw.flatten(), torch.tensor([1.0, 0.0, -2.0]))
    std = stub_loss(group_reward="mean", normalize_advantage=True).compute_targets(stub_td(**kw))
    torch.testing.assert_close(std["agents", "advantage"].flatten(), torch.tensor([1.0, 0.0, -1.0]))


# ---------------------------------------------------------------- the loss on real networks
N = 4


def traj(batch=(6,), seed=0):
    g = torch.Generator().manual_seed(seed)

    def obs():
        mask = torch.rand(*batch, N, generator=g) > 0.3
        mask[..., 0] = True
        return {
            "ego": torch.randn(*batch, N, E, generator=g),
            "neighbours": torch.randn(*batch, N, K, F, generator=g),
            "neighbour_mask": torch.rand(*batch, N, K, generator=g) > 0.5,
            "mask": mask,
            "action_mask": torch.stack([torch.ones_like(mask), mask], -1),
        }

    nxt = obs()
    nxt.update(reward=torch.randn(*batch, N, 1, generator=g), done=torch.rand(*batch, N, 1, generator=g) > 0.8)
    nxt["terminated"] = nxt["done"].clone()
    z = torch.zeros(*batch, 1, dtype=torch.bool)
    return TensorDict(
        {
            "agents": TensorDict(obs(), (*batch, N)),
            "next": TensorDict(
                {"agents": TensorDict(nxt, (*batch, N)), "done": z, "terminated": z, "truncated": z.clone()}, batch
            ),
        },
        batch,
    )


@pytest.fixture()
def setup():
    torch.manual_seed(0)
    actor, critic = make_actor(SIZES), make_critic(SIZES)
    loss = POCALoss(actor, critic, clip_value=None)
    td = traj()
    with torch.no_grad():
        actor(td)
    loss.compute_targets(td)
    return loss, td


def masked_mean(x, mask):
    return x.squeeze(-1)[mask].mean()


def grads(loss):
    return {n: p.grad.clone() for n, p in loss.named_parameters() if p.grad is not None}


def test_loss_keys_and_finite_gradients(setup):
    loss, td = setup
    out = loss(td)
    assert set(out.keys()) == {
        "loss_objective",
        "loss_critic",
        "loss_entropy",
        "entropy",
        "clip_fraction",
        "approx_kl",
        "explained_variance",
        "explained_variance_baseline",
        "loss_value",
        "loss_baseline",
    }
    assert all(v.shape == () and torch.isfinite(v) for v in out.values())
    assert not any(out[k].requires_grad for k in ("entropy", "loss_value", "loss_baseline"))
    sum(out[k] for k in POCALoss.LOSS_TERMS).backward()
    g = grads(loss)
    assert g and all(torch.isfinite(v).all() for v in g.values())
    assert any(n.startswith("actor_network") for n in g) and any(n.startswith("critic_network") for n in g)


def test_unit_ratio_gives_minus_mean_advantage_and_hand_critic_terms(setup):
    loss, td = setup
    m = td["agents", "mask"]
    out = loss(td)
    torch.testing.assert_close(out["loss_objective"], -masked_mean(td["agents", "advantage"], m))
    assert out["clip_fraction"] == 0 and out["approx_kl"].abs() < 1e-6
    crit = loss.critic_network(td.clone())
    G = td["agents", "value_target"]
    lv = masked_mean((G - crit["state_value"].unsqueeze(-2)) ** 2, m)
    lb = masked_mean((G - crit["agents", "baseline"]) ** 2, m)
    torch.testing.assert_close(out["loss_value"], lv)
    torch.testing.assert_close(out["loss_baseline"], lb)
    torch.testing.assert_close(out["loss_critic"], 0.5 * (lv + 0.5 * lb))
    torch.testing.assert_close(out["loss_entropy"], -5e-3 * out["entropy"])
    ent = torch.distributions.Categorical(logits=crit["agents", "logits"]).entropy()[m].mean()
    torch.testing.assert_close(out["entropy"], ent)


def test_ratio_clipping_by_hand(setup):
    loss, td = setup
    m, A = td["agents", "mask"], td["agents", "advantage"]
    td["agents", "action_log_prob"] -= math.log(1.5)  # every ratio = 1.5 > 1 + 0.2
    out = loss(td)
    expected = -masked_mean(torch.where(A > 0, 1.2, 1.5) * A, m)
    torch.testing.assert_close(out["loss_objective"], expected)
    assert out["clip_fraction"] == 1
    torch.testing.assert_close(out["approx_kl"], torch.tensor(0.5 - math.log(1.5)))


def test_value_clipping_by_hand(setup):
    loss, td = setup
    loss.clip_value = 0.2
    m, G = td["agents", "mask"], td["agents", "value_target"]
    crit = loss.critic_network(td.clone())
    V, b = crit["state_value"].unsqueeze(-2), crit["agents", "baseline"]
    td["state_value"] = crit["state_value"] - 1.0  # prediction moved +1 since collection
    td["agents", "baseline"] = b + 1.0  # and -1 for the baseline
    out = loss(td)
    lv = masked_mean(torch.maximum((G - V) ** 2, (G - (V - 0.8)) ** 2), m)
    lb = masked_mean(torch.maximum((G - b) ** 2, (G - (b + 0.8)) ** 2), m)
    torch.testing.assert_close(out["loss_value"], lv)
    torch.testing.assert_close(out["loss_baseline"], lb)


def test_garbage_in_inactive_slots_changes_no_loss_or_gradient(setup):
    loss, td = setup
    out = loss(td)
    sum(out[k] for k in POCALoss.LOSS_TERMS).backward()
    g0 = grads(loss)
    loss.zero_grad()
    dirty = td.clone()
    a, inactive = dirty["agents"], ~dirty["agents", "mask"]
    for key in ("ego", "neighbours", "advantage", "value_target", "baseline", "action_log_prob"):
        a[key][inactive] = 1e3 * torch.randn(a[key][inactive].shape)
    a["action"][inactive] = 1 - a["action"][inactive]
    a["neighbour_mask"][inactive] = True
    out2 = loss(dirty)
    sum(out2[k] for k in POCALoss.LOSS_TERMS).backward()
    for key in out.keys():
        torch.testing.assert_close(out2[key], out[key])
    for name, grad in grads(loss).items():
        torch.testing.assert_close(grad, g0[name])


def test_forward_computes_targets_when_missing():
    torch.manual_seed(0)
    actor = make_actor(SIZES)
    loss = POCALoss(actor, make_critic(SIZES))
    td = traj(batch=(2, 5))
    with torch.no_grad():
        actor(td)
    out = loss(td)
    assert torch.isfinite(out["loss_objective"]) and ("agents", "advantage") not in td.keys(True)


def chained_traj(batch=(2, 9), reset_at=4, seed=3):
    """``traj`` whose next observations are the following steps' (as a collector writes them),
    except before a reset at ``reset_at`` and after the last step."""
    td = traj(batch=batch, seed=seed)
    obs, nxt = td["agents"], td["next", "agents"]
    for key in ("ego", "neighbours", "neighbour_mask", "mask", "action_mask"):
        chained = nxt[key].clone()
        chained[:, :-1] = obs[key][:, 1:]
        chained[:, reset_at] = nxt[key][:, reset_at]  # the episode ended there: next is its last state
        nxt[key] = chained
    return td


def test_targets_reuse_the_next_steps_value_and_match_a_fresh_value_pass():
    """compute_targets takes V(s_{t+1}) from step t+1 where the observations agree; with a value
    network of its own (no reuse), or in other chunk sizes, the targets are the same."""
    from merge_rl.models.critic import make_value_module

    torch.manual_seed(0)
    actor, critic = make_actor(SIZES), make_critic(SIZES)
    td = chained_traj()
    with torch.no_grad():
        actor(td)
    reuse = POCALoss(actor, critic)
    fresh = POCALoss(actor, critic, make_value_module(critic))
    assert reuse.value_is_critics and not fresh.value_is_critics
    calls = []
    fresh_value = fresh.value_network.module
    hook = fresh_value.register_forward_hook(lambda m, i, o: calls.append(i[-1].shape[:-1].numel()))
    out_fresh = fresh.compute_targets(td.clone())
    hook.remove()
    hook = reuse.value_network.module.register_forward_hook(lambda m, i, o: calls.append(i[-1].shape[:-1].numel()))
    out_reuse = reuse.compute_targets(td.clone())
    hook.remove()
    assert calls == [18, 4]  # fresh: every next step; reuse: the steps before a reset and the last ones
    keys = [
        ("agents", "value_target"),
        ("agents", "advantage"),
        "empty_value_target",
        "state_value",
        ("agents", "baseline"),
    ]
    for key in keys:
        torch.testing.assert_close(out_reuse[key], out_fresh[key], rtol=1e-5, atol=1e-6)
    reuse.TARGET_CHUNK = 5
    chunked = reuse.compute_targets(td.clone())
    for key in keys:
        torch.testing.assert_close(chunked[key], out_fresh[key], rtol=1e-5, atol=1e-6)
    # pieces of at most 7 active agents (a step of more is a piece of its own)
    reuse.TARGET_CHUNK, reuse.TARGET_CHUNK_AGENTS, pieces = None, 7, []
    hook = reuse.critic_network.module.register_forward_hook(lambda m, i, o: pieces.append(i[3]))
    chunked = reuse.compute_targets(td.clone())
    hook.remove()
    assert len(pieces) > 2 and sum(len(p) for p in pieces) == td.numel()
    assert all(int(p.sum()) <= 7 or len(p) == 1 for p in pieces)
    for key in keys:
        torch.testing.assert_close(chunked[key], out_fresh[key], rtol=1e-5, atol=1e-6)


def test_without_the_counterfactual_baseline_the_advantage_is_the_return_minus_the_group_value():
    # G = 11 for both active slots; V(s_t) = -7 (stub_td), b = (10, 99, 13): A = G - V = 18 for both
    kw = dict(
        mask=[[1, 0, 1]], reward=[[1.0, 50.0, 3.0]], agent_done=[[False] * 3], next_v=[10.0], b=[10.0, 99.0, 13.0]
    )
    td = stub_loss(group_reward="mean", advantage="group_value").compute_targets(stub_td(**kw))
    torch.testing.assert_close(td["agents", "advantage"].flatten(), torch.tensor([18.0, 0.0, 18.0]))
    torch.testing.assert_close(td["agents", "value_target"].flatten(), torch.tensor([11.0, 0.0, 11.0]))
    with pytest.raises(ValueError, match="advantage must be one of"):
        stub_loss(advantage="none")


def test_value_norm_regresses_in_units_of_the_targets_running_statistics(setup):
    loss, td = setup
    normed = POCALoss(loss.actor_network, loss.critic_network, clip_value=None, value_norm=True)
    td = normed.compute_targets(td.exclude(("agents", "advantage")))
    stats = normed.value_norm
    G = td["agents", "value_target"][td["agents", "mask"]]
    torch.testing.assert_close(stats.normalize(G).mean(), torch.tensor(0.0), atol=1e-4, rtol=0)  # one update
    out = normed(td)
    crit = normed.critic_network(td.clone())
    m = td["agents", "mask"]
    z = stats.normalize
    lv = masked_mean((z(td["agents", "value_target"]) - z(crit["state_value"].unsqueeze(-2))) ** 2, m)
    torch.testing.assert_close(out["loss_value"], lv)
