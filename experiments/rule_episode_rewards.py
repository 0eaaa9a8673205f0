"""Episode reward of the rule policies on the training scenario: reference levels for learning curves.

    python experiments/rule_episode_rewards.py [--seeds 0 1 2 3 4] [--checkpoint RUN_OR_CKPT] [--overrides ...]

The training loop logs ``episode_reward``: per decision step, the mean reward over the active
agents, summed over the episode (``merge_rl.training.diagnostics.EpisodeTracker``). This script computes the same
quantity for each rule policy (and SUMO's own LC2013 via ``env.control=lc2013``) on the same
config, one episode per seed, so a learning curve can be read against them: ``random`` is where a
uniform policy starts, ``always_merge`` the best rule on the default road. With ``--checkpoint``,
the trained actor is scored too, sampling its actions (``trained_sampled``, as during training;
torch seeded per episode) and greedy (``trained_greedy``). The last column is the paired
difference to ``random`` on the same seeds (same traffic), mean ± 95% t-interval
(:func:`merge_rl.stats.paired_comparison`).
"""

from __future__ import annotations

import argparse

POLICIES = ("random", "always_merge", "gap_acceptance", "keep_lane", "lc2013")


def episode_reward(rollout) -> float:
    mask = rollout.get(("agents", "mask"))
    reward = rollout.get(("next", "agents", "reward")).squeeze(-1)
    team = (reward * mask).sum(-1) / mask.sum(-1).clamp_min(1)
    return float(team.sum())


def main() -> None:
    import torch

    from merge_rl.composition import compose
    from merge_rl.config import RuleConfig
    from merge_rl.envs import MergeEnv
    from merge_rl.policies import make_rule_policy
    from merge_rl.stats import mean_ci95, paired_comparison

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--policies", nargs="+", default=list(POLICIES), choices=POLICIES)
    parser.add_argument("--checkpoint", default=None, help="also score this trained policy (run folder or checkpoint)")
    parser.add_argument("--overrides", nargs="*", default=[])
    args = parser.parse_args()
    torch.set_num_threads(1)
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from merge_rl.training.policy import load_policy

    names = ["random", *[p for p in args.policies if p != "random"]]  # random first: the paired reference
    if args.checkpoint:
        names += ["trained_sampled", "trained_greedy"]
    print("| policy | " + " | ".join(f"seed {s}" for s in args.seeds) + " | mean ± 95% | minus random ± 95% |")
    print("|---|" + "---|" * (len(args.seeds) + 2))
    rows = []  # one per policy and seed: the paired comparison's input
    for name in names:
        overrides = [*args.overrides, *(["env.control=lc2013"] if name == "lc2013" else [])]
        cfg = compose(overrides)
        env = MergeEnv(cfg.env)
        values = []
        try:
            for seed in args.seeds:
                env.set_seed(seed)
                torch.manual_seed(seed)
                if name.startswith("trained"):
                    policy = load_policy(args.checkpoint, greedy=name == "trained_greedy", which="latest")
                else:
                    policy = make_rule_policy(name, RuleConfig(), env=cfg.env, seed=seed)
                mode = ExplorationType.DETERMINISTIC if name == "trained_greedy" else ExplorationType.RANDOM
                with set_exploration_type(mode), torch.no_grad():
                    values.append(episode_reward(env.rollout(10**7, policy, break_when_any_done=True)))
        finally:
            env.close()
        rows += [{"policy": name, "seed": seed, "episode_reward": v} for seed, v in zip(args.seeds, values)]
        mean, half = mean_ci95(values)
        if name == "random":
            paired = "-"
        else:
            c = paired_comparison(rows, name, metric="episode_reward", reference="random")
            paired = f"{c['diff_mean']:+.1f} ± {c['diff_half']:.1f}"
        print(
            f"| {name} | " + " | ".join(f"{v:.1f}" for v in values) + f" | {mean:.1f} ± {half:.1f} | {paired} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
