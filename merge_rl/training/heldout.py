"""Held-out probes and checkpoint scoring: what training measures beside its own episodes, on SUMO
envs of its own (:func:`side_env`), never touching training's random draws.

- :func:`probe_states` / :func:`merge_rl.training.probe.merge_probe`: the policy's P(merge) on a
  fixed set of keep-lane states (``logger.probe_seeds``), after every update;
- :func:`evaluate_greedy`: the greedy policy's episode metrics on ``logger.eval_seeds`` (``eval_*``),
  every ``logger.eval_every`` iterations;
- :func:`score_checkpoint`: under ``logger.best_by=validation``, the score of each checkpoint about
  to be written (``validation_*``; the per-seed returns go into its metadata).
"""

from __future__ import annotations

import dataclasses

import torch
from tensordict import TensorDictBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from merge_rl.config import ActionSet, Backend, Config
from merge_rl.envs import MergeEnv
from merge_rl.envs.summary import episode_summary
from merge_rl.models import rollout_policy
from merge_rl.training.checkpoints import VALIDATION_RETURNS
from merge_rl.training.diagnostics import team_rewards
from merge_rl.training.probe import keep_lane_states


def side_env(cfg: Config) -> MergeEnv:
    """An env of ``cfg.env`` beside training's collection: TraCI when the collector runs in this
    process (it holds the one libsumo), libsumo otherwise."""
    in_process = cfg.collector.backend == "local" and cfg.collector.workers == 1
    return MergeEnv(dataclasses.replace(cfg.env, backend=Backend.traci if in_process else Backend.libsumo))


def probe_states(cfg: Config) -> TensorDictBase | None:
    """The fixed probe of :mod:`merge_rl.training.probe` on ``cfg.logger.probe_seeds`` (None: no probe)."""
    if not cfg.logger.probe_seeds or cfg.env.actions != ActionSet.merge:
        return None
    env = side_env(cfg)
    try:
        with torch.random.fork_rng():  # training's own draws untouched
            return keep_lane_states(env, cfg.logger.probe_seeds, cfg.env.reward.merge_threshold_m)
    finally:
        env.close()


def heldout_episodes(policy, cfg: Config, seeded: bool) -> list[TensorDictBase]:
    """One episode of ``policy`` per seed of ``cfg.logger.eval_seeds`` (held out from training),
    without gradients; ``seeded``: torch seeded by each seed for the policy's draws, the caller's
    random state restored after, so that training's own draws are untouched (on :func:`side_env`).
    """
    env = side_env(cfg)
    episodes = []
    try:
        with torch.no_grad(), torch.random.fork_rng():
            for seed in cfg.logger.eval_seeds:
                env.set_seed(seed)
                if seeded:
                    torch.manual_seed(seed)
                episodes.append(env.rollout(10**7, policy, break_when_any_done=True))
    finally:
        env.close()
    return episodes


def evaluate_greedy(actor, cfg: Config) -> dict[str, float]:
    """Mean episode metrics (``eval_*``) of the greedy ``actor`` on ``cfg.logger.eval_seeds``."""
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        rows = [
            episode_summary(r.get(("next", "metrics")), cfg.env.episode_s) for r in heldout_episodes(actor, cfg, False)
        ]
    return {f"eval_{k}": sum(row[k] for row in rows) / len(rows) for k in rows[0]} if rows else {}


def score_checkpoint(actor, cfg: Config) -> dict[str, float]:
    """The checkpoint score of ``logger.best_by=validation``: ``validation_return``, the mean team
    return per episode on ``cfg.logger.eval_seeds`` (the quantity training maximises), plus
    ``validation_mean_delay_s`` and the per-seed returns (``validation_returns``). The policy acts
    as the evaluation's default trained policy does: sampling under ``env.actions=cooperative`` (``trained_sampled``), greedy otherwise; the draws are
    seeded by each seed, so every checkpoint meets the same traffic and random stream."""
    sampled = cfg.env.actions == ActionSet.cooperative
    mode = ExplorationType.RANDOM if sampled else ExplorationType.DETERMINISTIC
    with set_exploration_type(mode):
        episodes = heldout_episodes(rollout_policy(actor), cfg, seeded=True)
    returns = [float(team_rewards(r).sum()) for r in episodes]
    delays = [episode_summary(r.get(("next", "metrics")), cfg.env.episode_s)["mean_delay_s"] for r in episodes]
    return {
        "validation_return": sum(returns) / len(returns),
        "validation_mean_delay_s": sum(delays) / len(delays),
        VALIDATION_RETURNS: returns,  # per seed, in the checkpoint's metadata: the paired choice of a checkpoint
    }
