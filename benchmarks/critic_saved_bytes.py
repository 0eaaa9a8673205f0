"""What POCA's critic keeps for its backward, split into its per-agent, per-pair and per-deciding-pair terms.

    python benchmarks/critic_saved_bytes.py [--slots 253] [--deciding 12] [--steps 4] [--hidden 64]
                                            [--heads 4] [--neighbours 6]

The critic (:class:`merge_rl.models.critic.POCACritic`, freshly initialised, seed 0) over ``--steps``
synthetic steps of ``--slots`` active agents with ``--neighbours`` neighbours each, of which the
first ``k`` have a choice (``action_mask``); the bytes of the distinct storages autograd saves for
the backward (``torch.autograd.graph.saved_tensors_hooks``), per step, for: the value alone
(``V``: the observation encoder and the agent attention per agent), ``V`` + the baselines at
``k = 1`` and at ``k = --deciding`` and ``2 x --deciding``. Differences give the bytes per
(deciding agent, member of its set) pair, and at ``k = 1`` beyond ``V`` per pair of active agents
(the observation-action encoder per agent is in that figure). Saved tensors are a lower estimate of
a minibatch's peak (the forward's transients and the gradients come on top).
"""

from __future__ import annotations

import argparse
import json


def saved_bytes(critic, steps: int, slots: int, neighbours: int, deciding: int | None) -> float:
    """Bytes saved for the backward per step; ``deciding=None``: the value alone."""
    import torch

    ego, nb = torch.randn(steps, slots, 3), torch.randn(steps, slots, neighbours, 4)
    nm = torch.ones(steps, slots, neighbours, dtype=torch.bool)
    mask = torch.ones(steps, slots, dtype=torch.bool)
    action = torch.randint(0, 2, (steps, slots))
    legal = torch.ones(steps, slots, 2, dtype=torch.bool)
    legal[:, deciding or 0 :, 1] = False  # the first `deciding` agents have a choice
    seen = {}

    def pack(t):
        storage = t.untyped_storage()
        seen[storage.data_ptr()] = storage.nbytes()
        return t

    with torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
        if deciding is None:
            critic.value(ego, nb, nm, mask)
        else:
            critic(ego, nb, nm, mask, action, legal)
    return sum(seen.values()) / steps


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--slots", type=int, default=253, help="active agents per step")
    p.add_argument("--deciding", type=int, default=12, help="agents with a choice per step")
    p.add_argument("--steps", type=int, default=4)
    p.add_argument("--hidden", type=int, default=64)
    p.add_argument("--heads", type=int, default=4)
    p.add_argument("--neighbours", type=int, default=6)
    a = p.parse_args(argv)

    import torch

    from merge_rl.models.critic import POCACritic
    from merge_rl.models.sizes import ModelSizes

    torch.set_num_threads(1)
    torch.manual_seed(0)
    critic = POCACritic(ModelSizes(3, 4, a.hidden, a.heads, 2))
    n, k = a.slots, a.deciding
    value = saved_bytes(critic, a.steps, n, a.neighbours, None)
    one = saved_bytes(critic, a.steps, n, a.neighbours, 1)
    at_k = saved_bytes(critic, a.steps, n, a.neighbours, k)
    at_2k = saved_bytes(critic, a.steps, n, a.neighbours, 2 * k)
    per_deciding_pair = (at_2k - at_k) / (k * (n - 1))
    print(
        json.dumps(
            {
                "args": vars(a),
                "value_bytes_per_step": value,
                "sets_k1_bytes_per_step": one,
                "sets_bytes_per_step": at_k,
                "sets_2k_bytes_per_step": at_2k,
                "bytes_per_deciding_pair": per_deciding_pair,
                "bytes_per_active_pair_beyond_value_at_k1": (one - value) / n**2,
                "deciding_pairs_bytes_per_step": per_deciding_pair * k * (n - 1),
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
