"""The update's cheaper paths compute what the direct ones compute, on the same batch and seed: the
TD(lambda) returns as one scan over time against the step-by-step recursion, V(s_{t+1}) of MAPPO /
IPPO from the following step against a fresh pass, the actor on the decisions against the actor
on every active slot (every loss term and every gradient, POCA, MAPPO and IPPO), the multi-tensor
Adam against the per-parameter one."""

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn

import merge_rl.objectives.poca as poca_module
import merge_rl.objectives.ppo_baselines as ppo_module
import merge_rl.training.diagnostics as diagnostics
from merge_rl.models import ModelSizes, make_actor, make_critic
from merge_rl.models.actor import PolicyNet
from merge_rl.objectives import POCALoss, make_ippo_loss, make_mappo_loss
from merge_rl.objectives.poca import decision_mask, reverse_scan
from merge_rl.objectives.ppo_baselines import per_slot_returns
from merge_rl.training.update import loss_keys, make_optimiser

E, F, K, H, N = 3, 4, 5, 16, 6
SIZES = ModelSizes(E, F, hidden=H, heads=4)
GAMMA, LMBDA = 0.9, 0.8


def trajectory(workers=2, steps=24, seed=0) -> TensorDict:
    """``[W, T]`` steps as a collector writes them: each next observation is the following step's,
    except at an episode's end (step 9: terminated, step 16: truncated); agents leave (done) and
    slots are reused, some steps are empty, most active agents have one legal action."""
    g = torch.Generator().manual_seed(seed)
    shape = (workers, steps + 1, N)
    mask = torch.rand(shape, generator=g) > 0.4
    mask[:, 5:7] = False  # the zone empties and refills
    chooses = mask & (torch.rand(shape, generator=g) < 0.3)
    chooses[:, 2] = False  # a step where nobody chooses
    obs = {
        "ego": torch.randn(*shape, E, generator=g),
        "neighbours": torch.randn(*shape, K, F, generator=g),
        "neighbour_mask": torch.rand(*shape, K, generator=g) > 0.5,
        "mask": mask,
        "action_mask": torch.stack([torch.ones_like(mask), chooses], -1),
    }
    now = {k: v[:, :-1].clone() for k, v in obs.items()}
    nxt = {k: v[:, 1:].clone() for k, v in obs.items()}
    for t in (9, 16):  # the episode's last state, then a reset: the next step is another one
        fresh = {
            "ego": torch.randn(workers, N, E, generator=g),
            "neighbours": torch.randn(workers, N, K, F, generator=g),
            "neighbour_mask": torch.rand(workers, N, K, generator=g) > 0.5,
        }
        for key, value in fresh.items():
            nxt[key][:, t] = value
    nxt["reward"] = torch.randn(workers, steps, N, 1, generator=g)
    nxt["done"] = (torch.rand(workers, steps, N, 1, generator=g) > 0.8) & now["mask"].unsqueeze(-1)
    root = {k: torch.zeros(workers, steps, 1, dtype=torch.bool) for k in ("done", "terminated", "truncated")}
    root["done"][:, 9] = root["terminated"][:, 9] = True
    root["done"][:, 16] = root["truncated"][:, 16] = True
    return TensorDict(
        {
            "agents": TensorDict(now, (workers, steps, N)),
            "next": TensorDict({"agents": TensorDict(nxt, (workers, steps, N)), **root}, (workers, steps)),
        },
        (workers, steps),
    )


def test_reverse_scan_is_the_step_by_step_recursion():
    g = torch.Generator().manual_seed(0)
    a, c = torch.randn(3, 17, 4, generator=g), torch.rand(3, 17, 4, generator=g)
    x, want = torch.zeros(3, 4), torch.zeros(3, 17, 4)
    for t in reversed(range(17)):
        x = a[:, t] + c[:, t] * x
        want[:, t] = x
    torch.testing.assert_close(reverse_scan(a, c, dim=1), want)
    assert reverse_scan(torch.zeros(2, 0), torch.zeros(2, 0)).shape == (2, 0)


class _Pass(nn.Module):
    def forward(self, *xs):
        return xs if len(xs) > 1 else xs[0]


def test_poca_targets_equal_the_step_by_step_recursion():
    """The per-slot returns (leavers bootstrap from the group they left, cut at a reset, zero
    bootstrap at termination) and the empty zone's return, against the recursion step by step."""
    td = trajectory()
    g = torch.Generator().manual_seed(1)
    td["v"] = torch.randn(*td.shape, 1, generator=g)
    td["next", "v"] = torch.randn(*td.shape, 1, generator=g)
    td["agents", "b"] = torch.randn(*td.shape, N, 1, generator=g)
    critic = TensorDictModule(_Pass(), ["v", ("agents", "b")], ["state_value", ("agents", "baseline")])
    value = TensorDictModule(_Pass(), ["v"], ["state_value"])
    loss = POCALoss(make_actor(SIZES), critic, value, gamma=GAMMA, lmbda=LMBDA)
    out = loss.compute_targets(td.clone())

    nxt, mask = td["next"], td["agents", "mask"]
    own = torch.where(mask, nxt["agents", "reward"].squeeze(-1), 0)
    group = own.sum(-1) / mask.sum(-1).clamp_min(1)
    next_value = nxt["v"].squeeze(-1)
    root_cut = (nxt["done"] | nxt["truncated"]).squeeze(-1)
    root_cut[..., -1] = True
    cut = nxt["agents", "done"].squeeze(-1) | root_cut.unsqueeze(-1)
    discount = GAMMA * (~nxt["terminated"].squeeze(-1)).float()
    returns, empty = torch.zeros_like(own), torch.zeros_like(group)
    g_next, e_next = torch.zeros_like(own[..., 0, :]), torch.zeros_like(group[..., 0])
    for t in reversed(range(td.shape[-1])):
        v1 = next_value[..., t, None]
        boot = torch.where(cut[..., t, :], v1, (1 - LMBDA) * v1 + LMBDA * g_next)
        g_next = torch.where(mask[..., t, :], group[..., t, None] + discount[..., t, None] * boot, 0)
        returns[..., t, :] = g_next
        v1 = next_value[..., t]
        boot = torch.where(root_cut[..., t], v1, (1 - LMBDA) * v1 + LMBDA * e_next)
        e_next = group[..., t] + discount[..., t] * boot
        empty[..., t] = e_next
    torch.testing.assert_close(out["agents", "value_target"].squeeze(-1), returns)
    torch.testing.assert_close(out["empty_value_target"].squeeze(-1), empty)


def stepwise_per_slot_returns(
    reward, team_reward, value_next, mask, next_mask, leaving, root_cut, discount, lmbda, leavers
):
    """MAPPO's / IPPO's targets, one step at a time (the recursion as the module docstring states it)."""
    present = next_mask.any(-1)
    team_value = torch.where(next_mask, value_next, 0).sum(-1) / next_mask.sum(-1).clamp_min(1)
    returns = torch.zeros_like(reward)
    g_next, t_next = torch.zeros_like(reward[..., 0, :]), torch.zeros_like(team_reward[..., 0])
    for t in reversed(range(reward.shape[-2])):
        cut = root_cut[..., t]
        u = torch.where(present[..., t], team_value[..., t], torch.where(cut, 0, t_next))
        team_boot = torch.where(cut, u, (1 - lmbda) * u + lmbda * t_next)
        v1 = value_next[..., t, :]
        own = torch.where(cut.unsqueeze(-1), v1, (1 - lmbda) * v1 + lmbda * g_next)
        leave = {"group_value": u, "team_return": team_boot, "absorbing": torch.zeros_like(u)}[leavers]
        boot = torch.where(leaving[..., t, :], leave.unsqueeze(-1), own)
        g_next = torch.where(mask[..., t, :], reward[..., t, :] + discount[..., t, None] * boot, 0)
        t_next = team_reward[..., t] + discount[..., t] * team_boot
        returns[..., t, :] = g_next
    return returns


@pytest.mark.parametrize("leavers", ["group_value", "team_return", "absorbing"])
def test_mappo_targets_equal_the_step_by_step_recursion(leavers):
    td = trajectory(seed=2)
    g = torch.Generator().manual_seed(3)
    mask, next_mask = td["agents", "mask"], td["next", "agents", "mask"]
    reward = torch.where(mask, td["next", "agents", "reward"].squeeze(-1), 0)
    team = reward.sum(-1) / mask.sum(-1).clamp_min(1)
    value_next = torch.where(next_mask, torch.randn(mask.shape, generator=g), 0)
    leaving = td["next", "agents", "done"].squeeze(-1) & mask
    root_cut = td["next", "done"].squeeze(-1).clone()
    root_cut[..., -1] = True
    discount = GAMMA * (~td["next", "terminated"].squeeze(-1)).float()
    args = (reward, team, value_next, mask, next_mask, leaving, root_cut, discount, LMBDA, leavers)
    torch.testing.assert_close(per_slot_returns(*args), stepwise_per_slot_returns(*args))


def policy_rows(actor) -> list[int]:
    """The number of slots each call of the actor's ``PolicyNet`` computes (filled as it runs)."""
    net = next(m for m in actor.modules() if isinstance(m, PolicyNet))
    rows: list[int] = []
    net.register_forward_hook(lambda m, inputs, out: rows.append(int(inputs[3].sum())))
    return rows


def learner(name):
    """``(actor, loss)``: a fresh actor (seeded) and POCA's, MAPPO's or IPPO's loss around it."""
    torch.manual_seed(0)
    actor = make_actor(SIZES)
    if name == "poca":
        return actor, POCALoss(actor, make_critic(SIZES), gamma=GAMMA, lmbda=LMBDA)
    factory = {"mappo": make_mappo_loss, "ippo": make_ippo_loss}[name]
    return actor, factory(actor, SIZES, gamma=GAMMA, lmbda=LMBDA)


def loss_and_gradients(loss, td):
    loss.zero_grad(set_to_none=True)
    out = loss(td)
    sum(out.get(k) for k in loss_keys(loss, out)).backward()
    grads = {n: p.grad.clone() for n, p in loss.named_parameters() if p.grad is not None}
    return {k: v.detach().clone() for k, v in out.items()}, grads


def every_slot(monkeypatch):
    """The direct path: the actor on every active slot (``on_slots`` passing the data through)."""
    for module in (poca_module, ppo_module, diagnostics):
        monkeypatch.setattr(module, "on_slots", lambda actor, td, slots: td)


@pytest.mark.parametrize("name", ["poca", "mappo", "ippo"])
def test_the_actor_on_the_decisions_gives_every_loss_term_and_gradient_of_every_slot(name, monkeypatch):
    actor, loss = learner(name)
    td = trajectory(seed=4)
    with torch.no_grad():
        actor(td)
    loss.compute_targets(td)
    minibatch = td.reshape(-1)[torch.randperm(td.numel(), generator=torch.Generator().manual_seed(5))[:30]]
    decisions = decision_mask(minibatch)
    assert 0 < decisions.sum() < minibatch["agents", "mask"].sum() / 2  # most active agents have no choice
    rows = policy_rows(actor)
    out, grads = loss_and_gradients(loss, minibatch.clone())
    assert rows == [int(decisions.sum())]  # the actor ran on the decisions only
    kl = diagnostics.policy_kl(actor, td)
    every_slot(monkeypatch)
    rows.clear()
    want_out, want_grads = loss_and_gradients(loss, minibatch.clone())
    assert rows == [int(minibatch["agents", "mask"].sum())]
    assert out.keys() == want_out.keys() and grads.keys() == want_grads.keys()
    for key, value in want_out.items():
        torch.testing.assert_close(out[key], value, rtol=1e-5, atol=1e-6, msg=key)
    for key, value in want_grads.items():
        torch.testing.assert_close(grads[key], value, rtol=1e-5, atol=1e-6, msg=key)
    assert any(g.abs().sum() > 0 for n, g in grads.items() if "actor" in n)
    assert kl == pytest.approx(diagnostics.policy_kl(actor, td), rel=1e-4, abs=1e-7)


@pytest.mark.parametrize("name", ["mappo", "ippo"])
def test_mappo_takes_the_next_steps_values_from_the_following_steps(name, monkeypatch):
    _, loss = learner(name)
    td = trajectory(seed=6)
    calls: list[int] = []
    loss.critic_network.module.register_forward_hook(lambda m, inputs, out: calls.append(inputs[-1].shape[:-1].numel()))
    reused = loss.compute_targets(td.clone())
    # the whole batch, then only the next steps that no following step holds: the two episode ends
    # and the batch's last step, per worker
    assert calls == [td.numel(), 3 * td.shape[0]]
    monkeypatch.setattr(
        ppo_module, "next_step_values", lambda td, value, keys, compute: compute(td["next"].select(*keys))
    )
    fresh = loss.compute_targets(td.clone())
    for key in (("agents", "value_target"), ("agents", "advantage"), ("agents", "state_value")):
        torch.testing.assert_close(reused[key], fresh[key], rtol=1e-5, atol=1e-6)


def test_the_multi_tensor_adam_gives_the_parameters_of_the_per_parameter_one():
    from merge_rl.config import AlgoConfig

    td = trajectory(seed=7)
    params = []
    for optimiser_of in (
        lambda loss: make_optimiser(loss, AlgoConfig(), 1)[0],
        lambda loss: torch.optim.Adam(loss.parameters(), lr=AlgoConfig().lr),
    ):
        actor, loss = learner("poca")
        with torch.no_grad():
            actor(td)
        loss.compute_targets(td)
        optimiser = optimiser_of(loss)
        for step in range(3):
            optimiser.zero_grad()
            out = loss(td.reshape(-1)[step * 12 : (step + 1) * 12])
            sum(out.get(k) for k in loss_keys(loss, out)).backward()
            optimiser.step()
        params.append([p.detach().clone() for p in loss.parameters()])
    assert all(torch.equal(a, b) for a, b in zip(*params))


def test_the_critics_wider_buckets_give_the_losses_and_gradients_of_the_narrower_ones():
    """``bucket_overhead_pairs`` only moves the cut between buckets of steps (fewer, more padded)."""
    from merge_rl.models.critic import POCACritic

    actor, loss = learner("poca")
    td = trajectory(seed=8)
    with torch.no_grad():
        actor(td)
    loss.compute_targets(td)
    critic = loss.critic_network.module
    sizes = []
    wrapped = critic._bucket_sizes
    critic._bucket_sizes = lambda counts: sizes.append(wrapped(counts)) or sizes[-1]
    results = []
    for overhead in (POCACritic.bucket_overhead_pairs, 0):
        critic.bucket_overhead_pairs = overhead
        results.append(loss_and_gradients(loss, td.reshape(-1).clone()))
    value_buckets = sizes[0], sizes[len(sizes) // 2]  # each run's first cut: every step, for V
    assert len(value_buckets[1]) > len(value_buckets[0])  # no overhead: a bucket per distinct agent count
    (out, grads), (want_out, want_grads) = results
    for key, value in want_out.items():
        torch.testing.assert_close(out[key], value, rtol=1e-5, atol=1e-6, msg=key)
    for key, value in want_grads.items():
        torch.testing.assert_close(grads[key], value, rtol=1e-5, atol=1e-6, msg=key)
