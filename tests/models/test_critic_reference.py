"""The fast MA-POCA critic against a straightforward reference: one set built per agent and step.

``reference_critic`` is the definition (Cohen et al. 2021, Eq. 5-6) written as plainly as possible:
for every step, ``V = f(RSA({g(o_j)}), n/N)`` over its active agents, and for every active agent
``i`` the set ``{g(o_i)} + {h(o_j, a_j) : j != i}`` passed through the same attention
(``EntityAttention.forward``) and head. The critic's batched path (row-wise encoders once, sets
assembled from pairwise logits, buckets of steps) must give the same values and gradients.
"""

import pytest
import torch

from merge_rl.models.attention import EntityAttention
from merge_rl.models.critic import POCACritic
from merge_rl.models.sizes import ModelSizes

E, F, K, H, HEADS, A = 3, 4, 5, 16, 4, 3
SIZES = ModelSizes(E, F, H, HEADS, A)


def reference_critic(critic: POCACritic, ego, neighbours, neighbour_mask, mask, action):
    """``(V [R, 1], b [R, N, 1])`` for rows ``[R, N, ...]``, one set at a time."""
    rows, n_slots = mask.shape
    values, baselines = [], []
    for r in range(rows):
        active = mask[r].nonzero().flatten()
        n = len(active)
        frac = torch.full((1,), n / n_slots)
        e, nb, nbm = ego[r, active], neighbours[r, active], neighbour_mask[r, active]
        obs = critic.obs_encoder(e, nb, nbm)  # [n, H]
        onehot = torch.nn.functional.one_hot(action[r, active], critic.n_actions).to(e.dtype)
        obs_act = critic.obs_action_encoder(torch.cat([e, onehot], -1), nb, nbm)
        every = torch.ones(n, dtype=torch.bool)
        if n:
            _, pooled = critic.agents(obs, every)
        else:
            pooled = torch.zeros(obs.shape[-1])  # the all-masked pooling
        values.append(critic.head(torch.cat([pooled, frac])))
        b = torch.zeros(n_slots, 1)
        for i in range(n):
            entities = torch.cat([obs_act[:i], obs[i : i + 1], obs_act[i + 1 :]])
            _, pooled_i = critic.agents(entities, every)
            b = b.index_put((active[i : i + 1],), critic.head(torch.cat([pooled_i, frac]))[None])
        baselines.append(b)
    return torch.stack(values), torch.stack(baselines)


def random_rows(rows=24, n_slots=7, seed=0):
    g = torch.Generator().manual_seed(seed)
    mask = torch.rand(rows, n_slots, generator=g) < torch.rand(rows, 1, generator=g)  # 0..N agents
    mask[0] = False
    mask[1] = True
    mask[2] = False
    mask[2, 3] = True  # one agent, not in slot 0
    ego = torch.randn(rows, n_slots, E, generator=g)
    neighbours = torch.randn(rows, n_slots, K, F, generator=g)
    neighbour_mask = torch.rand(rows, n_slots, K, generator=g) > 0.4
    action = torch.randint(0, A, (rows, n_slots), generator=g)
    # garbage in the inactive slots: must change nothing
    ego[~mask] = 1e3
    neighbours[~mask] = -1e3
    action[~mask] = -7
    return ego, neighbours, neighbour_mask, mask, action


def grads(module, outputs, weights):
    module.zero_grad()
    sum((o * w).sum() for o, w in zip(outputs, weights)).backward()
    return [p.grad.clone() for p in module.parameters()]


@pytest.mark.parametrize("bucket_rows, bucket_pairs", [(None, None), (5, None), (None, 60), (3, 20)])
def test_critic_matches_the_one_set_per_agent_reference(bucket_rows, bucket_pairs):
    torch.manual_seed(0)
    critic = POCACritic(SIZES)
    critic.bucket_rows, critic.bucket_pairs = bucket_rows, bucket_pairs
    x = random_rows()
    mask = x[3]
    v_ref, b_ref = reference_critic(critic, *x)
    v, b = critic(*x)
    torch.testing.assert_close(v, v_ref, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(b, b_ref, rtol=1e-5, atol=1e-5)
    assert torch.equal(b[~mask], torch.zeros_like(b[~mask]))
    g = torch.Generator().manual_seed(5)
    weights = (torch.randn(v.shape, generator=g), torch.randn(b.shape, generator=g))
    for fast, ref in zip(grads(critic, (v, b), weights), grads(critic, reference_critic(critic, *x), weights)):
        torch.testing.assert_close(fast, ref, rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(critic.value(*x[:4]), v_ref, rtol=1e-5, atol=1e-5)


def test_critic_keeps_leading_batch_dims():
    torch.manual_seed(0)
    critic = POCACritic(SIZES)
    x = random_rows(rows=12)
    v, b = critic(*(t.reshape(3, 4, *t.shape[1:]) for t in x))
    v_ref, b_ref = critic(*x)
    torch.testing.assert_close(v, v_ref.reshape(3, 4, 1))
    torch.testing.assert_close(b, b_ref.reshape(3, 4, -1, 1))


def test_counterfactual_attention_equals_one_attend_per_set():
    """Row i of ``attend_counterfactual`` is ``attend`` on the set with entity i's own projection."""
    torch.manual_seed(1)
    att = EntityAttention(6, H, HEADS)
    g = torch.Generator().manual_seed(2)
    x_own, x_other = torch.randn(2, 3, 5, 6, generator=g)
    mask = torch.rand(3, 5, generator=g) > 0.3
    mask[0] = False
    own, other = att.project(x_own, mask), att.project(x_other, mask)
    pooled = att.attend_counterfactual(own, other, mask)  # [3, 5, H]
    for i in range(5):
        mixed = [torch.cat([o[:, :i], w[:, i : i + 1], o[:, i + 1 :]], 1) for w, o in zip(own, other)]
        _, ref = att.attend(*mixed, mask)
        torch.testing.assert_close(pooled[:, i], ref, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("rows, size", [(37, 4), (5, 6), (3, 3), (20, 17)])
def test_fused_attention_packs_small_sets_without_changing_results(rows, size):
    """fused_attention (packed small sets, PyTorch's fused kernel) = the plain masked softmax, on
    active queries, with gradients; empty sets stay finite."""
    from merge_rl.models.attention import _einsum_attention, fused_attention

    g = torch.Generator().manual_seed(rows)
    q, k, v = (torch.randn(rows, size, HEADS, 8, generator=g, requires_grad=True) for _ in range(3))
    mask = torch.rand(rows, size, generator=g) > 0.3
    mask[0] = False
    weights = torch.randn(rows, size, HEADS, 8, generator=g) * mask[..., None, None]
    outs, grads = [], []
    for fn in (fused_attention, _einsum_attention):
        out = fn(q, k, v, mask)
        assert torch.isfinite(out).all()
        outs.append(torch.where(mask[..., None, None], out, 0))
        grads.append(torch.autograd.grad((out * weights).sum(), (q, k, v)))
    torch.testing.assert_close(outs[0], outs[1], rtol=1e-5, atol=1e-6)
    for a, b in zip(*grads):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)
