"""A small on-policy (PPO-style) training loop for MA-POCA, MAPPO and IPPO on any env that follows
the agent-slot key contract of :class:`~merge_rl.envs.MergeEnv`.

Pieces, reusable by the SUMO training app (which adds config, logging, checkpoints):

* :func:`env_dims` reads ``ego_dim``/``neighbour_dim``/``n_actions``/``n_slots`` from the specs;
* :func:`make_actor_and_loss` / :func:`make_loss` build the shared actor and the loss of
  ``"poca"``, ``"mappo"`` or ``"ippo"``;
* :func:`make_collector`, :func:`make_buffer`: TorchRL's ``Collector`` and an on-policy
  ``ReplayBuffer`` (without-replacement minibatches over one batch);
* :func:`optimise`: one iteration's epochs of minibatch updates, returning mean diagnostics;
* :func:`batch_stats`: team reward and agent counts of a collected batch;
* :func:`train_on_env`: the loop (collect -> ``loss.compute_targets`` -> flatten -> buffer ->
  :func:`optimise`).
"""
from __future__ import annotations

import time
from collections import defaultdict
from collections.abc import Callable

import torch
from tensordict import TensorDictBase
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement
from torchrl.envs import EnvBase
from torchrl.objectives import LossModule

from merge_rl.models import make_actor, make_critic
from merge_rl.objectives import POCALoss, make_ippo_loss, make_mappo_loss
from merge_rl.objectives.poca import decision_mask

ALGOS = ("poca", "mappo", "ippo")


def env_dims(env: EnvBase) -> dict[str, int]:
    """``ego_dim``, ``neighbour_dim``, ``n_actions`` and ``n_slots`` from ``env``'s specs."""
    obs = env.observation_spec["agents"]
    action = env.full_action_spec["agents", "action"]
    return dict(ego_dim=obs["ego"].shape[-1], neighbour_dim=obs["neighbours"].shape[-1],
                n_actions=int(action.space.n), n_slots=obs["mask"].shape[-1])


def make_loss(
    algo: str, actor, *, ego_dim: int, neighbour_dim: int, n_actions: int = 2, hidden: int = 128,
    heads: int = 4, **loss_kwargs,
) -> LossModule:
    """The loss of ``algo`` (one of :data:`ALGOS`) around ``actor``, with a fresh critic of the
    given width; ``loss_kwargs`` (``gamma``, ``lmbda``, ``entropy_coeff``, ...) go to the loss."""
    if algo == "poca":
        critic = make_critic(ego_dim, neighbour_dim, hidden, heads, n_actions)
        return POCALoss(actor, critic, **loss_kwargs)
    if algo in ("mappo", "ippo"):
        factory = make_mappo_loss if algo == "mappo" else make_ippo_loss
        return factory(actor, ego_dim, neighbour_dim, hidden, heads, **loss_kwargs)
    raise ValueError(f"algo must be one of {ALGOS}, got {algo!r}")


def make_actor_and_loss(env: EnvBase, algo: str, *, hidden: int = 128, heads: int = 4, **loss_kwargs):
    """``(actor, loss)`` sized from ``env``'s specs (see :func:`make_loss`)."""
    d = env_dims(env)
    actor = make_actor(d["ego_dim"], d["neighbour_dim"], hidden, heads, d["n_actions"])
    loss = make_loss(algo, actor, ego_dim=d["ego_dim"], neighbour_dim=d["neighbour_dim"],
                     n_actions=d["n_actions"], hidden=hidden, heads=heads, **loss_kwargs)
    return actor, loss


def loss_keys(loss: LossModule, out: TensorDictBase) -> tuple[str, ...]:
    """The terms of ``out`` to backpropagate: ``POCALoss.LOSS_TERMS`` (its ``loss_value`` and
    ``loss_baseline`` are detached diagnostics), else every ``loss_*`` entry (TorchRL's PPO)."""
    terms = getattr(loss, "LOSS_TERMS", None)
    return tuple(terms) if terms else tuple(k for k in out.keys() if k.startswith("loss_"))


def make_collector(env: EnvBase, actor, frames_per_batch: int, total_frames: int, **kwargs) -> Collector:
    """TorchRL ``Collector``; frames are env (root) steps, batches ``[*env.batch_size, T]``."""
    kwargs.setdefault("auto_register_policy_transforms", False)
    return Collector(env, actor, frames_per_batch=frames_per_batch, total_frames=total_frames, **kwargs)


def make_buffer(frames_per_batch: int, minibatch_size: int) -> ReplayBuffer:
    """On-policy buffer over one flattened batch, sampled without replacement."""
    return ReplayBuffer(storage=LazyTensorStorage(frames_per_batch), sampler=SamplerWithoutReplacement(),
                        batch_size=minibatch_size)


def module_parameters(loss: LossModule) -> dict[str, list[torch.nn.Parameter]]:
    """``{"actor": [...], "critic": [...]}``: the loss's parameters by network (critic = every
    parameter not of the actor), clipped separately: the critic's gradient norm is orders of
    magnitude above the actor's, so one clip over both would shrink the actor's step."""
    groups: dict[str, list[torch.nn.Parameter]] = {"actor": [], "critic": []}
    for name, p in loss.named_parameters():
        groups["actor" if name.startswith("actor_network") else "critic"].append(p)
    return groups


def optimise(
    loss: LossModule, optimiser: torch.optim.Optimizer, buffer: ReplayBuffer, *, epochs: int,
    minibatch_size: int, max_grad_norm: float,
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
            norms = {name: torch.nn.utils.clip_grad_norm_(ps, max_grad_norm)
                     for name, ps in groups.items() if ps}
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


@torch.no_grad()
def target_stats(batch: TensorDictBase) -> dict[str, float]:
    """Diagnostics of a batch whose targets are computed: ``decision_share`` (decisions / active
    agent-steps), ``advantage_std`` (spread of the raw ``G - b`` over decisions, before
    standardisation; ``b`` = POCA's baseline, else the agent's value)."""
    mask, decisions = batch.get(("agents", "mask")), decision_mask(batch)
    out = {"decision_share": float(decisions.sum() / mask.sum().clamp_min(1))}
    baseline = batch.get(("agents", "baseline"), None)
    if baseline is None:
        baseline = batch.get(("agents", "state_value"), None)
    target = batch.get(("agents", "value_target"), None)
    if baseline is not None and target is not None and decisions.any():
        out["advantage_std"] = float((target - baseline)[decisions].std(correction=0))
    return out


@torch.no_grad()
def policy_kl(actor, batch: TensorDictBase) -> float:
    """Approximate KL (Schulman's k3) of the current policy from the one that collected
    ``batch``, over its decisions: how far one iteration's update moved the policy."""
    decisions = decision_mask(batch)
    if not decisions.any():
        return 0.0
    dist = actor.get_dist(batch.select(*actor.in_keys, strict=False))
    action = torch.where(batch.get(("agents", "mask")), batch.get(("agents", "action")), 0)
    log_ratio = (dist.log_prob(action) - batch.get(("agents", "action_log_prob")))[decisions]
    return float(((log_ratio.exp() - 1) - log_ratio).mean())


@torch.no_grad()
def batch_stats(batch: TensorDictBase) -> dict[str, float]:
    """``team_reward``: mean over steps with an active agent of the mean active-agent reward (the
    group reward of :class:`POCALoss`); ``agents``: mean active slots per step; ``episodes``:
    episode ends in the batch."""
    mask = batch.get(("agents", "mask"))
    reward = torch.where(mask, batch.get(("next", "agents", "reward")).squeeze(-1), 0)
    n = mask.sum(-1)
    busy = n > 0
    team = (reward.sum(-1)[busy] / n[busy]).mean() if busy.any() else torch.zeros(())
    return dict(team_reward=float(team), agents=float(n.float().mean()),
                episodes=int(batch.get(("next", "done")).sum()))


def train_on_env(
    env: EnvBase, loss: LossModule, actor, *, frames_per_batch: int, total_frames: int, epochs: int,
    minibatch_size: int, lr: float, max_grad_norm: float, seed: int,
    callback: Callable[[int, dict], None] | None = None,
) -> dict[str, list]:
    """Train ``loss`` (whose actor is ``actor``) on ``env`` and return the history.

    Each iteration collects ``frames_per_batch`` env steps (a multiple of ``env.batch_size.numel()``),
    computes the targets on the ``[*B, T]`` batch, flattens it into the buffer and runs
    :func:`optimise` with Adam over all of ``loss``'s parameters. ``callback(iteration, record)``
    sees each record. Returns ``{key: [value per iteration]}`` with ``frames`` (cumulative),
    the :func:`batch_stats`, the :func:`optimise` means and ``wall_s`` (cumulative).
    """
    n_envs = max(1, env.batch_size.numel())
    if frames_per_batch % n_envs:
        raise ValueError(f"frames_per_batch={frames_per_batch} is not a multiple of {n_envs} envs")
    torch.manual_seed(seed)
    env.set_seed(seed)
    collector = make_collector(env, actor, frames_per_batch, total_frames)
    buffer = make_buffer(frames_per_batch, minibatch_size)
    optimiser = torch.optim.Adam(loss.parameters(), lr=lr)
    history: dict[str, list] = defaultdict(list)
    frames, start = 0, time.perf_counter()
    try:
        for i, batch in enumerate(collector):
            frames += batch.numel()
            loss.compute_targets(batch)
            buffer.empty()
            buffer.extend(batch.reshape(-1))
            record = {"frames": frames, **batch_stats(batch)}
            record.update(target_stats(batch))
            record.update(optimise(loss, optimiser, buffer, epochs=epochs, minibatch_size=minibatch_size,
                                   max_grad_norm=max_grad_norm), policy_kl=policy_kl(actor, batch))
            collector.update_policy_weights_()
            record["wall_s"] = time.perf_counter() - start
            for key, value in record.items():
                history[key].append(value)
            if callback is not None:
                callback(i, record)
    finally:
        collector.shutdown()
    return dict(history)
