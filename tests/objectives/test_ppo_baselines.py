"""MAPPO / IPPO ablations: targets on the merge data, masking, a uniform train-loop interface."""

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn

from merge_rl.models import ModelSizes, make_actor
from merge_rl.objectives import MergeIPPOLoss, MergeMAPPOLoss, make_ippo_loss, make_mappo_loss

E, F, K, H, N = 3, 4, 5, 16, 4
SIZES = ModelSizes(E, F, hidden=H, heads=4)


class _Pass(nn.Module):
    def forward(self, x):
        return x


def hand_td():
    # slot 0 acts at t=0 and leaves (done, terminated); slot 1 acts at t=0,1. Per-agent rewards
    # t0: (1, 3), t1: (100 in the empty slot, 2). V_i(s_t): t0 (5, 6), t1 (0, 7); next: (0, 7), (0, 8).
    mask = torch.tensor([[True, True], [False, True]])
    done = torch.tensor([[True, False], [False, False]]).unsqueeze(-1)
    return TensorDict(
        {
            "agents": TensorDict({"mask": mask, "v": torch.tensor([[5.0, 6.0], [0.0, 7.0]]).unsqueeze(-1)}, (2, 2)),
            "next": TensorDict(
                {
                    "agents": TensorDict(
                        {
                            "reward": torch.tensor([[1.0, 3.0], [100.0, 2.0]]).unsqueeze(-1),
                            "done": done,
                            "terminated": done.clone(),
                            "mask": torch.tensor([[False, True], [False, True]]),
                            "v": torch.tensor([[0.0, 7.0], [0.0, 8.0]]).unsqueeze(-1),
                        },
                        (2, 2),
                    ),
                    "done": torch.zeros(2, 1, dtype=torch.bool),
                    "terminated": torch.zeros(2, 1, dtype=torch.bool),
                },
                [2],
            ),
        },
        [2],
    )


@pytest.mark.parametrize("cls", [MergeMAPPOLoss, MergeIPPOLoss])
@pytest.mark.parametrize(
    "leavers, leaver_target",
    [
        # slot 0 leaves at t0; the state it left holds slot 1 alone, V = 7 there
        ("group_value", 2 + 0.9 * 7),  # r + gamma V(state left)
        # r + gamma ((1 - lmbda) V(state left) + lmbda T_1), the team's return T_1 = 2 + .9 * 8 = 9.2
        ("team_return", 2 + 0.9 * (0.5 * 7 + 0.5 * 9.2)),
        ("absorbing", 2.0),  # its return stops when it leaves
    ],
)
def test_targets_by_hand_with_group_reward_under_each_leaver_rule(cls, leavers, leaver_target):
    critic = TensorDictModule(_Pass(), [("agents", "v")], [("agents", "state_value")])
    loss = cls(make_actor(SIZES), critic, gamma=0.9, lmbda=0.5, normalize_advantage=False, leavers=leavers)
    td = loss.compute_targets(hand_td())
    # mean group reward r = (2, 2). Slot 1 t1 (batch end): 2 + .9*8 = 9.2; t0: 2 + .9*(.5*7 + .5*9.2) = 9.29
    target = td["agents", "value_target"].squeeze(-1)
    torch.testing.assert_close(target[0], torch.tensor([leaver_target, 9.29]))
    torch.testing.assert_close(target[1], torch.tensor([0.0, 9.2]))
    torch.testing.assert_close(td["agents", "advantage"].squeeze(-1)[0], torch.tensor([leaver_target - 5, 3.29]))
    torch.testing.assert_close(td["agents", "state_value"].squeeze(-1), torch.tensor([[5.0, 6.0], [0.0, 7.0]]))


def test_a_leaver_into_an_empty_zone_takes_the_teams_return_through_the_empty_steps():
    # slot 0 alone leaves at t0, the zone is empty at t1, a new agent enters at t2 (value 4 there),
    # the batch ends at t2 with next value 6; rewards (scaled) t0: 1, t2: 3 (t1: none, no agent)
    mask = torch.tensor([[True], [False], [True]])
    td = TensorDict(
        {
            "agents": TensorDict({"mask": mask, "v": torch.tensor([[5.0], [0.0], [4.0]]).unsqueeze(-1)}, (3, 1)),
            "next": TensorDict(
                {
                    "agents": TensorDict(
                        {
                            "reward": torch.tensor([[1.0], [9.0], [3.0]]).unsqueeze(-1),
                            "done": torch.tensor([[True], [False], [False]]).unsqueeze(-1),
                            "mask": torch.tensor([[False], [True], [True]]),
                            "v": torch.tensor([[0.0], [4.0], [6.0]]).unsqueeze(-1),
                        },
                        (3, 1),
                    ),
                    "done": torch.zeros(3, 1, dtype=torch.bool),
                    "terminated": torch.zeros(3, 1, dtype=torch.bool),
                },
                [3],
            ),
        },
        [3],
    )
    critic = TensorDictModule(_Pass(), [("agents", "v")], [("agents", "state_value")])
    for leavers, expected in [
        # t1 -> t2: the zone at t2 holds the new agent (V 4); T_2 = 3 + .9*6 = 8.4, T_1 = 0 + .9*(.5*4 + .5*8.4)
        # = 5.58; the state slot 0 left (t1) is empty: its value is T_1 (lambda 1 through the empty step)
        ("group_value", 1 + 0.9 * 5.58),
        ("team_return", 1 + 0.9 * 5.58),
        ("absorbing", 1.0),
    ]:
        loss = MergeMAPPOLoss(
            make_actor(SIZES),
            critic,
            gamma=0.9,
            lmbda=0.5,
            normalize_advantage=False,
            leavers=leavers,
        )
        out = loss.compute_targets(td.clone())
        torch.testing.assert_close(out["agents", "value_target"][0, 0, 0], torch.tensor(expected))
        torch.testing.assert_close(out["agents", "value_target"][2, 0, 0], torch.tensor(8.4))


def test_an_unknown_leaver_rule_is_refused():
    critic = TensorDictModule(_Pass(), [("agents", "v")], [("agents", "state_value")])
    with pytest.raises(ValueError, match="leavers must be one of"):
        MergeMAPPOLoss(make_actor(SIZES), critic, leavers="vanish")


def test_individual_reward_option():
    critic = TensorDictModule(_Pass(), [("agents", "v")], [("agents", "state_value")])
    loss = MergeIPPOLoss(
        make_actor(SIZES),
        critic,
        gamma=0.9,
        lmbda=0.5,
        group_reward="none",
        normalize_advantage=False,
        leavers="absorbing",
    )
    td = loss.compute_targets(hand_td())
    # own rewards: slot 0 gets 1 and leaves; slot 1 gets 3 then 2: 3 + .9*(.5*7 + .5*(2 + .9*8))
    torch.testing.assert_close(td["agents", "value_target"][0, :, 0], torch.tensor([1.0, 10.29]))


def test_group_reward_none_is_reachable_from_the_config_for_the_baselines_only():
    from merge_rl.composition import compose
    from merge_rl.config import ConfigError

    assert compose(["algo=mappo", "algo.group_reward=none"]).algo.group_reward == "none"
    with pytest.raises(ConfigError, match="algo.group_reward=none is for algo=mappo"):
        compose(["algo.group_reward=none"])
    with pytest.raises(Exception, match="algo.leavers"):  # Hydra refuses a value outside the enum
        compose(["algo=ippo", "algo.leavers=vanish"])


def traj(batch=(2, 5), seed=0):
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
                {"agents": TensorDict(nxt, (*batch, N)), "done": z, "terminated": z, "truncated": z}, batch
            ),
        },
        batch,
    )


def loss_and_rollout(factory):
    """A fresh actor, ``factory``'s loss around it and :func:`traj` with the actor's actions."""
    torch.manual_seed(0)
    actor = make_actor(SIZES)
    loss = factory(actor, SIZES)
    td = traj()
    with torch.no_grad():
        actor(td)
    return actor, loss, td


@pytest.mark.parametrize("factory", [make_mappo_loss, make_ippo_loss])
def test_compute_targets_then_minibatch_loss(factory):
    actor, loss, td = loss_and_rollout(factory)
    loss.compute_targets(td)
    adv, m = td["agents", "advantage"].squeeze(-1), td["agents", "mask"]
    torch.testing.assert_close(adv[m].mean(), torch.tensor(0.0), atol=1e-5, rtol=0)
    assert torch.all(adv[~m] == 0)
    mb = td.reshape(-1)[:7]
    out = loss(mb)
    assert {"loss_objective", "loss_critic", "loss_entropy", "approx_kl", "explained_variance"} <= set(out.keys())
    assert all(v.shape == () for v in out.values())
    # the logged entropy is over the decisions (active, two legal actions), as POCA's
    decisions = mb["agents", "mask"] & mb["agents", "action_mask"].all(-1)
    torch.testing.assert_close(out["entropy"], actor.get_dist(mb).entropy()[decisions].mean().detach())
    sum(v for k, v in out.items() if k.startswith("loss_")).backward()
    g = [p.grad for p in loss.parameters() if p.grad is not None]
    assert g and all(torch.isfinite(x).all() for x in g)

    # garbage in inactive slots changes no loss term
    dirty = mb.clone()
    a, inactive = dirty["agents"], ~dirty["agents", "mask"]
    for key in ("ego", "neighbours", "advantage", "value_target", "state_value", "action_log_prob"):
        a[key][inactive] = 1e3 * torch.randn(a[key][inactive].shape)
    out2 = loss(dirty)
    for key in ("loss_objective", "loss_critic", "loss_entropy", "explained_variance"):
        torch.testing.assert_close(out2[key], out[key])


@pytest.mark.parametrize("centralised", [True, False])
def test_value_net_on_the_active_slots_equals_every_slot(centralised):
    """Outside vmap the per-agent value skips the padding slots: same values and gradients as the
    every-slot path it takes under TorchRL's vmap, an empty step included."""
    from merge_rl.models.agent_value import AgentValueNet

    torch.manual_seed(0)
    net = AgentValueNet(ModelSizes(E, F, H, 4, neighbour_hidden=8), centralised)
    ego, neighbours = torch.randn(3, 5, 12, E), torch.randn(3, 5, 12, K, F)
    neighbour_mask, mask = torch.rand(3, 5, 12, K) < 0.5, torch.rand(3, 5, 12) < 0.3
    mask[0, 0] = False
    every = net._values(ego, neighbours, neighbour_mask, mask, 12, net.encoder)
    active = net(ego, neighbours, neighbour_mask, mask)
    torch.testing.assert_close(active, every, atol=1e-6, rtol=1e-5)
    assert torch.all(active[~mask] == 0)
    for a, b in zip(
        torch.autograd.grad(active.sum(), list(net.parameters()), allow_unused=True),
        torch.autograd.grad(every.sum(), list(net.parameters()), allow_unused=True),
    ):
        if a is not None:
            torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-4)
    vmapped = torch.vmap(net)(*(x.unsqueeze(0) for x in (ego, neighbours, neighbour_mask, mask)))[0]
    torch.testing.assert_close(vmapped, every, atol=1e-6, rtol=1e-5)


@pytest.mark.parametrize("factory", [make_mappo_loss, make_ippo_loss])
def test_absorbing_leavers_give_torchrls_multiagent_gae_targets(factory):
    """``leavers="absorbing"`` is TorchRL's ``MultiAgentGAE`` with a leaver's slot terminated: the
    same targets on the active slots (data where an active agent that does not leave is active
    at the next step and the next observation is the following step's, as in the env's data)."""
    from torchrl.objectives.utils import ValueEstimators

    _, loss, td = loss_and_rollout(factory)
    for key in ("ego", "neighbours", "neighbour_mask", "mask", "action_mask"):
        td["next", "agents", key][:, :-1] = td["agents", key][:, 1:]  # batch [2, T]
    mask, done = td["agents", "mask"], td["next", "agents", "done"]
    done |= (mask & ~td["next", "agents", "mask"]).unsqueeze(-1)
    td["next", "agents", "terminated"] = done.clone()
    loss.leavers = "absorbing"
    ours = loss.compute_targets(td.clone())
    gae = td.clone()
    reward = gae["next", "agents", "reward"] * loss.reward_scale
    group = torch.where(mask.unsqueeze(-1), reward, 0).sum(-2, keepdim=True) / mask.sum(-1)[..., None, None]
    gae["next", "agents", "gae_reward"] = group.expand_as(reward)
    gae["next", "agents", "gae_done"] = done
    gae["next", "agents", "gae_terminated"] = done.clone()
    loss.set_keys(reward=("agents", "gae_reward"), done=("agents", "gae_done"), terminated=("agents", "gae_terminated"))
    loss.make_value_estimator(ValueEstimators.MAGAE, gamma=loss.target_gamma, lmbda=loss.target_lmbda)
    loss.value_estimator(gae)
    for key in ("state_value", "value_target"):
        torch.testing.assert_close(ours["agents", key][mask], gae["agents", key][mask], atol=1e-5, rtol=1e-4)


@pytest.mark.parametrize("factory", [make_mappo_loss, make_ippo_loss])
def test_the_logged_diagnostics_come_from_the_losss_own_pass(factory):
    """``entropy`` and ``explained_variance`` are those of a separate pass of each net (same
    parameters, same minibatch), while each net runs once per loss call."""
    actor, loss, td = loss_and_rollout(factory)
    loss.compute_targets(td)
    mb = td.reshape(-1)[:7]
    with torch.no_grad():  # the policy moved a little since the rollout
        for p in actor.parameters():
            p.add_(0.05 * torch.randn_like(p))
    calls = {"actor": 0, "critic": 0}
    nets = {"actor": actor.module[0].module, "critic": loss.critic_network.module}
    hooks = [
        net.register_forward_hook(lambda *_, n=name: calls.__setitem__(n, calls[n] + 1)) for name, net in nets.items()
    ]
    out = loss(mb)
    for h in hooks:
        h.remove()
    assert calls == {"actor": 1, "critic": 1}
    with torch.no_grad():
        decisions = mb["agents", "mask"] & (mb["agents", "action_mask"].sum(-1) > 1)
        entropy = actor.get_dist(mb).entropy()[decisions].mean()
        m = mb["agents", "mask"]
        target = mb["agents", "value_target"][m]
        pred = loss.critic_network(mb.select(*loss.critic_network.in_keys))["agents", "state_value"][m]
        ev = 1 - (target - pred).var(correction=0) / (target.var(correction=0) + 1e-8)
    torch.testing.assert_close(out["entropy"], entropy, rtol=0, atol=0)
    torch.testing.assert_close(out["explained_variance"], ev, rtol=0, atol=0)
    assert not out["entropy"].requires_grad and not out["explained_variance"].requires_grad
