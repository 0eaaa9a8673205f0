"""Masked entity attention: masking, permutation, all-masked sets."""

import torch

from merge_rl.models.attention import EntityAttention, ObservationEncoder, masked_set_mean, run_layers


def test_masked_set_mean_matches_hand_computation():
    x = torch.tensor([[[1.0, 2.0], [3.0, 4.0], [100.0, 100.0]]])
    mask = torch.tensor([[True, True, False]])
    assert torch.equal(masked_set_mean(x, mask), torch.tensor([[2.0, 3.0]]))
    assert torch.equal(masked_set_mean(x, torch.zeros_like(mask)), torch.zeros(1, 2))


def test_masked_entities_do_not_change_active_outputs():
    torch.manual_seed(0)
    att = EntityAttention(4, hidden=16, heads=4)
    x = torch.randn(5, 6, 4)
    mask = torch.rand(5, 6) > 0.4
    mask[:, 0] = True
    out, pooled = att(x, mask)
    garbage = torch.where(mask.unsqueeze(-1), x, 1e3 * torch.randn_like(x))
    out2, pooled2 = att(garbage, mask)
    torch.testing.assert_close(out2, out)
    torch.testing.assert_close(pooled2, pooled)
    assert torch.all(out[~mask] == 0)


def test_permuting_entities_permutes_outputs_and_keeps_pool():
    torch.manual_seed(1)
    att = EntityAttention(4, hidden=16, heads=2)
    x, mask = torch.randn(3, 5, 4), torch.rand(3, 5) > 0.3
    perm = torch.tensor([3, 0, 4, 1, 2])
    out, pooled = att(x, mask)
    out_p, pooled_p = att(x[:, perm], mask[:, perm])
    torch.testing.assert_close(out_p, out[:, perm])
    torch.testing.assert_close(pooled_p, pooled)


def test_all_masked_gives_zeros_and_finite_grads():
    torch.manual_seed(2)
    att = EntityAttention(4, hidden=8, heads=2)
    x = torch.randn(2, 3, 4, requires_grad=True)
    mask = torch.zeros(2, 3, dtype=torch.bool)
    out, pooled = att(x, mask)
    assert torch.equal(out, torch.zeros_like(out)) and torch.equal(pooled, torch.zeros_like(pooled))
    (out.sum() + pooled.sum()).backward()
    assert all(torch.isfinite(p.grad).all() for p in att.parameters() if p.grad is not None)
    assert torch.isfinite(x.grad).all()


def test_observation_encoder_shapes_and_no_neighbours():
    torch.manual_seed(3)
    enc = ObservationEncoder(3, 4, hidden=16, heads=4)
    ego, nb = torch.randn(2, 5, 3), torch.randn(2, 5, 6, 4)
    nmask = torch.zeros(2, 5, 6, dtype=torch.bool)
    h = enc(ego, nb, nmask)
    assert h.shape == (2, 5, 16) and torch.isfinite(h).all()
    # without neighbours the output depends on ego only
    torch.testing.assert_close(enc(ego, torch.randn_like(nb), nmask), h)


def test_run_layers_is_the_modules_call_bit_for_bit():
    torch.manual_seed(4)
    layers = torch.nn.Sequential(torch.nn.Linear(4, 8), torch.nn.ReLU(), torch.nn.LayerNorm(8), torch.nn.Linear(8, 3))
    x = torch.randn(7, 4)
    assert torch.equal(run_layers(layers, x), layers(x))
    other = torch.nn.Tanh()  # not one of the layers it knows: called as usual
    assert torch.equal(run_layers(other, x), other(x))


def test_unpacked_attention_equals_the_packed_one():
    """``pack=False`` (rollouts) computes the same sets as the packed default, to float rounding."""
    torch.manual_seed(5)
    att = EntityAttention(4, hidden=16, heads=4)
    x, mask = torch.randn(40, 4, 4), torch.rand(40, 4) > 0.3  # 40 sets of 4: packed by default
    out, pooled = att(x, mask)
    out_u, pooled_u = att(x, mask, pack=False)
    torch.testing.assert_close(out_u, out, rtol=0, atol=1e-6)
    torch.testing.assert_close(pooled_u, pooled, rtol=0, atol=1e-6)
