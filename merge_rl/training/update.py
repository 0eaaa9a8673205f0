"""The update phase: one iteration's learning on a collected batch, and the CPU threads it runs on.

:func:`update` is the phase the loop calls: :func:`learn` (targets on the ``[*B, T]`` batch, the
on-policy buffer, ``algo.epochs`` of minibatch steps by :func:`optimise`) under the learner's
threads (:func:`idle_cpus`). :func:`make_optimiser` and :func:`make_buffer` build what it works
on. The benchmarks (``benchmarks/profile_update.py``, ``benchmarks/scale_agents.py``) time these
same functions.
"""

from __future__ import annotations

import contextlib
import os
import time
from collections import defaultdict

import torch
from tensordict import TensorDictBase
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement
from torchrl.objectives import LossModule

from merge_rl.config import AlgoConfig, LRSchedule
from merge_rl.training.diagnostics import policy_kl, target_stats

#: ``learner_threads=None``: at most this process's CPUs, at most torch's default at import (it honours
#: OMP_NUM_THREADS, which launchers such as Ray set per job), so that parallel jobs on one machine
#: do not oversubscribe it; read once, before any ``train`` call sets the threads to 1. Of those, the
#: ones no other process is running on when an update starts (:func:`idle_cpus`).
DEFAULT_LEARNER_THREADS = min(len(os.sched_getaffinity(0)), torch.get_num_threads())


def idle_cpus(limit: int, samples: int = 3) -> int:
    """How many of ``limit`` CPUs no other thread is running on now: ``limit`` minus the runnable
    threads other than this one (``/proc/loadavg``'s running count, the largest of a few samples
    1 ms apart), at least 1; ``limit`` where Linux's count is not available.

    Why: torch's intra-op threads meet at a barrier after every operation, and the update runs
    thousands of small ones; with a thread whose CPU another process holds, each barrier waits for a
    scheduler time slice. Measured on 2 cores with one other busy process (a recorded default batch,
    ``benchmarks/profile_update.py``'s phase): 2 threads 41-58 s, 1 thread 3.2 s; on the idle machine
    2 threads beat 1 (cooperative update 8.9 vs 12.2 s per iteration).
    """
    try:
        running = 0
        for i in range(samples):
            if i:
                time.sleep(0.001)
            with open("/proc/loadavg") as f:
                running = max(running, int(f.read().split()[3].split("/")[0]))
    except (OSError, ValueError, IndexError):
        return limit
    return max(1, min(limit, limit - (running - 1)))


@contextlib.contextmanager
def torch_threads(n: int):
    """torch's intra-op threads set to ``n`` inside the block, restored after it."""
    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def update(
    loss: LossModule,
    optimiser: torch.optim.Optimizer,
    buffer: ReplayBuffer,
    batch: TensorDictBase,
    actor,
    a: AlgoConfig,
    learner_threads: int | None,
) -> dict[str, float]:
    """The loop's update phase: :func:`learn` on ``batch`` with ``learner_threads`` intra-op threads
    (None: the idle ones of :data:`DEFAULT_LEARNER_THREADS`, counted now), one thread again after
    it; the diagnostics, plus ``learner_threads``."""
    threads = learner_threads or idle_cpus(DEFAULT_LEARNER_THREADS)
    with torch_threads(threads):  # the workers wait meanwhile: their cores are free
        record = learn(loss, optimiser, buffer, batch, actor, a)
    record["learner_threads"] = threads
    return record


def make_optimiser(loss: LossModule, a: AlgoConfig, n_iterations: int):
    """Adam over every parameter of ``loss`` and the ``algo.lr_schedule`` (stepped once per iteration).

    ``foreach=True``: torch's multi-tensor Adam, the same arithmetic as its per-parameter loop (the
    CPU default; bit-identical parameters after an update) in a few fused calls over the ~50
    parameter tensors instead of ~15 operations each: a third less optimiser time per step."""
    optimiser = torch.optim.Adam(loss.parameters(), lr=a.lr, foreach=True)
    linear = a.lr_schedule == LRSchedule.linear
    schedule = (lambda i: max(0.0, 1.0 - i / n_iterations)) if linear else (lambda i: 1.0)
    return optimiser, torch.optim.lr_scheduler.LambdaLR(optimiser, schedule)


def make_buffer(frames_per_batch: int, minibatch_size: int) -> ReplayBuffer:
    """On-policy buffer over one flattened batch, sampled without replacement."""
    return ReplayBuffer(
        storage=LazyTensorStorage(frames_per_batch), sampler=SamplerWithoutReplacement(), batch_size=minibatch_size
    )


def learn(
    loss: LossModule,
    optimiser: torch.optim.Optimizer,
    buffer: ReplayBuffer,
    batch: TensorDictBase,
    actor,
    a: AlgoConfig,
) -> dict[str, float]:
    """One iteration's learning on ``batch``: targets on the ``[*B, T]`` batch, flattened into the
    on-policy buffer, ``a.epochs`` of minibatch updates; returns the update's diagnostics."""
    loss.compute_targets(batch)
    buffer.empty()
    buffer.extend(batch.reshape(-1))
    targets = target_stats(batch)
    record = optimise(
        loss, optimiser, buffer, epochs=a.epochs, minibatch_size=a.minibatch_size, max_grad_norm=a.max_grad_norm
    )
    record.update(targets, policy_kl=policy_kl(actor, batch))
    return record


def module_parameters(loss: LossModule) -> dict[str, list[torch.nn.Parameter]]:
    """``{"actor": [...], "critic": [...]}``: the loss's parameters by network (critic = every
    parameter not of the actor), clipped separately: the critic's gradient norm is orders of
    magnitude above the actor's, so one clip over both would shrink the actor's step."""
    groups: dict[str, list[torch.nn.Parameter]] = {"actor": [], "critic": []}
    for name, p in loss.named_parameters():
        groups["actor" if name.startswith("actor_network") else "critic"].append(p)
    return groups


def loss_keys(loss: LossModule, out: TensorDictBase) -> tuple[str, ...]:
    """The terms of ``out`` to backpropagate: ``POCALoss.LOSS_TERMS`` (its ``loss_value`` and
    ``loss_baseline`` are detached diagnostics), else every ``loss_*`` entry (TorchRL's PPO)."""
    terms = getattr(loss, "LOSS_TERMS", None)
    return tuple(terms) if terms else tuple(k for k in out.keys() if k.startswith("loss_"))


def optimise(
    loss: LossModule,
    optimiser: torch.optim.Optimizer,
    buffer: ReplayBuffer,
    *,
    epochs: int,
    minibatch_size: int,
    max_grad_norm: float,
) -> dict[str, float]:
    """``epochs`` passes of minibatch updates over the ``len(buffer)`` steps in ``buffer`` (whose
    targets are already computed). Gradients are norm-clipped to ``max_grad_norm`` per network
    (:func:`module_parameters`). Returns the mean of every scalar loss output, plus ``loss``
    (the summed terms), ``grad_norm_actor`` / ``grad_norm_critic`` (before clipping) and
    ``skipped_steps``: minibatches whose loss or gradient was not finite, skipped without
    touching the parameters."""
    groups = module_parameters(loss)
    sums: dict[str, float] = defaultdict(float)
    n = 0
    for _ in range(epochs):
        for _ in range(max(1, len(buffer) // minibatch_size)):
            out = loss(buffer.sample())
            total = sum(out.get(k) for k in loss_keys(loss, out))
            optimiser.zero_grad(set_to_none=True)
            if not torch.isfinite(total):  # a numerical fault: skip the step, count it
                sums["skipped_steps"] += 1
                continue
            total.backward()
            norms = {name: torch.nn.utils.clip_grad_norm_(ps, max_grad_norm) for name, ps in groups.items() if ps}
            if not all(torch.isfinite(v) for v in norms.values()):
                optimiser.zero_grad(set_to_none=True)
                sums["skipped_steps"] += 1
                continue
            optimiser.step()
            for key, value in out.items():
                if isinstance(value, torch.Tensor) and value.numel() == 1:
                    sums[key] += float(value.detach())
            sums["loss"] += float(total.detach())
            for name, norm in norms.items():
                sums[f"grad_norm_{name}"] += float(norm)
            n += 1
    skipped = sums.pop("skipped_steps", 0.0)
    return {**{k: v / max(n, 1) for k, v in sums.items()}, "skipped_steps": skipped}
