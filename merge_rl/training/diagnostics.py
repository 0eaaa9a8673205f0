"""What one training iteration measured: the batch, its targets, the update and the traffic.

Pure functions of TensorDicts (and one small tracker), logged by :mod:`merge_rl.training.loop`.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from merge_rl.envs import metrics_dict
from merge_rl.models.actor import on_slots
from merge_rl.objectives.poca import decision_mask, selected_mean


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
    dist = actor.get_dist(on_slots(actor, batch.select(*actor.in_keys, strict=False), decisions))
    action = torch.where(batch.get(("agents", "mask")), batch.get(("agents", "action")), 0)
    log_ratio = (dist.log_prob(action) - batch.get(("agents", "action_log_prob")))[decisions]
    return float(((log_ratio.exp() - 1) - log_ratio).mean())


@torch.no_grad()
def batch_stats(batch: TensorDictBase) -> dict[str, float]:
    """``team_reward``: mean over steps with an active agent of the mean active-agent reward (the
    group reward of :class:`POCALoss`); ``agents``: mean active slots per step; ``episodes``:
    episode ends in the batch."""
    n = batch.get(("agents", "mask")).sum(-1)
    team = selected_mean(team_rewards(batch), n > 0)
    return dict(
        team_reward=float(team), agents=float(n.float().mean()), episodes=int(batch.get(("next", "done")).sum())
    )


def traffic_stats(batch: TensorDictBase) -> dict[str, float]:
    """Merges, safety counts, overflow, speed and each reward term of a SUMO batch ({} for an env
    without ``metrics``, such as the synthetic games)."""
    if "metrics" not in batch.get("next").keys():
        return {}
    m = metrics_dict(batch.get(("next", "metrics")))
    merges, failures = float(m["merges"].sum()), float(m["merge_failures"].sum())
    agent_steps = max(float(batch.get(("agents", "mask")).sum()), 1.0)
    terms = {k: float(v.sum()) / agent_steps for k, v in m.items() if k.startswith("reward_")}
    return dict(
        merge_rate=merges / max(merges + failures, 1.0),
        collisions=float(m["collisions"].sum()),
        emergency_brakes=float(m["emergency_brakes"].sum()),
        overflow=float(m["overflow"].sum()),
        mean_speed=float(m["mean_speed"].mean()),
        **terms,
    )  # reward_<term>: per agent-step


def team_rewards(batch: TensorDictBase) -> torch.Tensor:
    """``[*B, T]``: the mean reward of the active agents at each step (0 with none active): the
    team reward whose sum over an episode is its return (:class:`EpisodeTracker`, validation)."""
    return selected_mean(batch.get(("next", "agents", "reward")).squeeze(-1), batch.get(("agents", "mask")), dim=-1)


class EpisodeTracker:
    """Sums the team reward of each worker's running episode across batches; returns finished ones."""

    def __init__(self) -> None:
        self.running: torch.Tensor | None = None

    def update(self, batch: TensorDictBase) -> list[float]:
        team = team_rewards(batch)
        done = batch.get(("next", "done")).squeeze(-1)
        team, done = team.reshape(-1, team.shape[-1]), done.reshape(-1, done.shape[-1])
        if self.running is None:
            self.running = torch.zeros(team.shape[0])
        finished = []
        for t in range(team.shape[-1]):
            self.running += team[:, t]
            for w in torch.nonzero(done[:, t]).flatten().tolist():
                finished.append(float(self.running[w]))
                self.running[w] = 0.0
        return finished
