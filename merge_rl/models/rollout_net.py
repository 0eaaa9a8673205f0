""":meth:`PolicyNet.decide` in numpy, for a rollout step's few rows.

Why: a collector step runs the actor on one to three agents. At that size a torch operation costs
its dispatch (a few microseconds), not its arithmetic, and the net is some forty of them: the
rollout policy was ~15% of a collector worker's time (``py-spy``, default scenario), more than
TorchRL's own bookkeeping around the step. numpy's operations on such arrays cost a fraction of
that. The arrays are views of the torch parameters (the same memory), so an in-place update (the
optimiser, a weight push) is seen at once; a replaced parameter is found by its storage address
and the views are taken again. The same operations as the torch net, in float32: the logits agree
to float rounding (``tests/models/test_sampling_policy.py``).
"""

from __future__ import annotations

import numpy as np
from torch import nn


class NumpyPolicyNet:
    """The numpy twin of a :class:`merge_rl.models.actor.PolicyNet` (its parameters by reference).

    ``logits(ego [M, E], neighbours [M, K, F], neighbour_mask [M, K])`` -> ``[M, n_actions]``, as
    ``PolicyNet.decide``: every row attends over its neighbours (a row that sees none pools to
    zeros), no packing of small sets.
    """

    def __init__(self, net: nn.Module) -> None:
        self.net = net
        enc = net.encoder
        att = enc.neighbours
        self.heads = att.heads
        self.eps = att.norm.eps
        # (module, parameter name) of every parameter the logits read, in a fixed order
        self._slots = [
            (enc.ego[0], "weight"), (enc.ego[0], "bias"),
            (att.embed[0], "weight"), (att.embed[0], "bias"),
            (att.qkv, "weight"), (att.qkv, "bias"),
            (att.proj, "weight"), (att.proj, "bias"),
            (att.norm, "weight"), (att.norm, "bias"),
            (enc.out[0], "weight"), (enc.out[0], "bias"),
            (net.head[0], "weight"), (net.head[0], "bias"),
            (net.head[2], "weight"), (net.head[2], "bias"),
        ]  # fmt: skip
        for module, kind in ((enc.ego, nn.ReLU), (att.embed, nn.ReLU), (enc.out, nn.ReLU), (net.head, nn.ReLU)):
            if len(module) < 2 or not isinstance(module[1], kind):
                raise TypeError(f"NumpyPolicyNet: unexpected layers {module}")
        self._storages: tuple[int, ...] | None = None
        self._w: list[np.ndarray] = []

    def _weights(self) -> list[np.ndarray]:
        params = [module._parameters[name] for module, name in self._slots]
        storages = tuple(p.data_ptr() for p in params)
        if storages != self._storages:
            # weights transposed once (views of the same memory): x @ w.T is a plain matmul
            self._w = [p.detach().numpy().T if p.ndim == 2 else p.detach().numpy() for p in params]
            self._storages = storages
        return self._w

    def logits(self, ego: np.ndarray, neighbours: np.ndarray, neighbour_mask: np.ndarray) -> np.ndarray:
        we, be, wn, bn, wqkv, bqkv, wp, bp, gn, bnorm, wo, bo, w1, b1, w2, b2 = self._weights()
        rows, size = neighbour_mask.shape
        keep = neighbour_mask[..., None]
        # the neighbours' residual self-attention (EntityAttention.project / attend)
        h = np.maximum(np.where(keep, neighbours, 0) @ wn + bn, 0)  # [M, K, W]
        width = h.shape[-1]
        d = width // self.heads
        qkv = (h @ wqkv + bqkv).reshape(rows, size, 3, self.heads, d).transpose(2, 0, 3, 1, 4)  # [3, M, h, K, d]
        q, k, v = qkv[0], qkv[1], qkv[2]
        key_ok = neighbour_mask | ~neighbour_mask.any(-1, keepdims=True)  # a set with none attends to all
        s = (q @ k.transpose(0, 1, 3, 2)) * np.float32(d**-0.5)
        s = np.where(key_ok[:, None, None, :], s, -np.inf)
        s = np.exp(s - s.max(-1, keepdims=True))
        s /= s.sum(-1, keepdims=True)
        att = (s @ v).transpose(0, 2, 1, 3).reshape(rows, size, width)
        x = h + att @ wp + bp
        mu = x.mean(-1, keepdims=True)
        x = x - mu
        x = x / np.sqrt((x * x).mean(-1, keepdims=True) + np.float32(self.eps)) * gn + bnorm
        m = keep.astype(np.float32)
        pooled = (x * m).sum(-2) / np.maximum(m.sum(-2), 1)  # masked mean; zeros where none is seen
        # ego MLP, the encoder's output layer, the head
        e = np.maximum(ego @ we + be, 0)
        z = np.maximum(np.concatenate([e, pooled], -1) @ wo + bo, 0)
        return np.maximum(z @ w1 + b1, 0) @ w2 + b2
