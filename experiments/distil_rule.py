"""Distil a rule into the actor: a checkpoint whose policy is the rule, softened, to start training from.

    python experiments/distil_rule.py OUT [--rule zipper] [--zipper-m 150] [--p 0.95]
                                          [--seeds 0 1 2 3] [--epochs 300] [OVERRIDE ...]

Why: every recipe that explored a tuned rule's move ended at always_merge. Started *at* the rule,
a learner that keeps it (or improves on it) has a gradient that sees the rule's gain and lacked
only the exploration; one that drifts away from it does not see that gain.

The rule drives the env (the training config composed with the OVERRIDEs, e.g.
``experiment=cooperative env.av_lane_changes=sumo_merges env.demand=medium``) on the training
seeds ``--seeds``. At every decision of an AV whose merge is legal, the target puts ``--p`` on the
rule's lane intent and the rest on the other one (cruise, both); every other AV's target is the
rule's action. The actor (built from the config, ``model.*`` included) is fitted to those targets
by cross-entropy with Adam; OUT is a checkpoint of its loss module (the critic untrained) and the
config, which ``init=OUT`` starts a training from. Prints the fit's mean P(target action).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path


def main(argv=None) -> None:
    import torch
    from torchrl.checkpoint import Checkpoint
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from merge_rl import compose
    from merge_rl.actions import action_set
    from merge_rl.config import ConfigError, RuleConfig
    from merge_rl.envs import MergeEnv
    from merge_rl.objectives.registry import build_learner
    from merge_rl.policies import make_rule_policy

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("out", type=Path)
    p.add_argument("--rule", default="zipper")
    p.add_argument("--zipper-m", type=float, default=150.0)
    p.add_argument("--p", type=float, default=0.95, help="target probability of the rule's lane intent")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3])
    p.add_argument("--epochs", type=int, default=300)
    p.add_argument("overrides", nargs="*")
    a = p.parse_intermixed_args(argv)
    if not 0.5 < a.p <= 1.0:
        raise SystemExit(f"--p must be in (0.5, 1], got {a.p}")
    if a.out.exists():
        raise SystemExit(f"{a.out} exists; remove it or choose another folder")
    torch.set_num_threads(1)
    torch.manual_seed(0)
    cfg = compose(a.overrides)
    acts = action_set(cfg.env.actions)
    keep, merge = acts.table[0, 0], acts.table[1, 0]
    if merge < 0:
        raise ConfigError(f"env.actions={acts.name}: no merge action to distil a merge rule into")
    env = MergeEnv(cfg.env)
    rule = make_rule_policy(a.rule, RuleConfig(zipper_m=a.zipper_m), env=cfg.env, seed=0)
    try:
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            rollouts = []
            for seed in a.seeds:
                env.set_seed(seed)
                rollouts.append(env.rollout(10_000, rule, break_when_any_done=True))
        actor, loss = build_learner(cfg, env)
    finally:
        env.close()
    data = torch.cat(rollouts)
    active = data["agents", "mask"]
    action, legal = data["agents", "action"], data["agents", "action_mask"]
    target = torch.nn.functional.one_hot(action, acts.n_actions).float()
    choice = legal[..., merge] & active  # a lane intent to choose: the rule's gets p, the other the rest
    other = torch.where(action == merge, keep, merge)
    soft = a.p * torch.nn.functional.one_hot(action, acts.n_actions).float()
    soft += (1 - a.p) * torch.nn.functional.one_hot(other, acts.n_actions).float()
    target = torch.where(choice[..., None], soft, target)
    optimiser = torch.optim.Adam(actor.parameters(), lr=1e-3)
    for epoch in range(a.epochs):
        dist = actor.get_dist(data.exclude(("agents", "action")))
        logp = torch.log_softmax(dist.logits.masked_fill(~legal, -1e9), -1)
        ce = -(target * logp).sum(-1)[active].mean()
        optimiser.zero_grad()
        ce.backward()
        optimiser.step()
    with torch.no_grad():
        probs = torch.softmax(actor.get_dist(data.exclude(("agents", "action"))).logits.masked_fill(~legal, -1e9), -1)
        p_rule = probs.gather(-1, action[..., None]).squeeze(-1)
    print(
        f"{int(active.sum())} decisions ({int(choice.sum())} with a lane intent to choose) over seeds {a.seeds}; "
        f"cross-entropy {float(ce.detach()):.4f}; mean P(the rule's action) {float(p_rule[choice].mean()):.3f} "
        f"where there is a choice, {float(p_rule[active & ~choice].mean()):.3f} elsewhere"
    )
    config = json.loads(json.dumps(dataclasses.asdict(cfg), default=str))
    Checkpoint(loss=loss, config=config).save(
        a.out, metadata={"counters": {"iteration": 0, "frames": 0}, "distilled": f"{a.rule}, p {a.p}"}
    )
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
