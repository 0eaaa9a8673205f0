"""End-to-end learning on the two synthetic games of merge_rl.envs.synthetic (pure torch, no SUMO).

1. The "only one may go" game (SyntheticMergeEnv). The optimum is a team reward of 1.0 per step
with an agent present (first-come-first-served); random play earns about 0.2 and a ticket-blind
policy that only lowers its go-probability plateaus near 0.4. Budget per seed: 26 iterations x
1024 env steps (32 envs x 32 steps, 6 slots), 4 epochs of 512-step minibatches, Adam 3e-3, hidden
32, gamma 0.9, lambda 0.9, entropy 0.01, constant lr (so a shorter run is the start of a longer
one). Learning is not monotone: a policy near 0.95 now and then collapses for a few iterations (to
0.25-0.7) and recovers, so the mean of the last 3 of 48 iterations swung 0.77-0.97 between seeds
and between float roundings of one seed (learner_threads 1 and 2), and after 48 iterations POCA,
IPPO and MAPPO all sit at 0.86-0.97. What separates them is how soon they first play the
coordination: each seed's best 4-iteration mean within 26 iterations, median over three seeds,
measured (shared, loaded 2-core CPU; any three of seeds 0-3, both roundings) POCA 0.891-0.908,
IPPO 0.773-0.831, MAPPO 0.606-0.705 (one rounding); per run POCA 0.78-0.93, IPPO 0.74-0.84. The
test asserts 0.86 on seeds 0-2: it fails for a learner without the counterfactual baseline
(IPPO's independent critics, MAPPO's centralised V).

2. The credit-assignment game (SyntheticCreditEnv: 32 slots, about 26 agents present, arriving
and leaving; each agent should go iff its own gap is open; shared team reward = the fraction of
present agents that chose right). Optimum exactly 1.0 per busy step, any gap-blind policy 0.5
(both derived in the env's docstring). The shared reward buries agent i's own effect (1/n) under
the other n - 1 agents' stochastic actions; MA-POCA's baseline b_i sees those actions and
removes them, IPPO's V_i(o_i) and MAPPO's V(o_1..o_n) do not. Budget: 30 iterations x 128 env
steps (4 envs x 32 steps = 3840 steps, about 100k agent-steps), 4 epochs of 64-step minibatches,
Adam 3e-3, grad clip 1, hidden 32, heads 2, gamma 0.5, lambda 0.5, entropy 0.01 (the defaults of
experiments/synthetic_credit.py; its table is experiments/results/synthetic_credit.md). Measured
(same loaded CPU, final team reward after 30 iterations, seeds 0 / 1 / 2):

    POCA   0.972 / 0.978 / 0.973   (about 45-50 s a run)
    IPPO   0.901 / 0.898 / 0.902   (about 14 s)
    MAPPO  0.901 / 0.917 / 0.847   (about 16 s)

and after 40 iterations POCA 0.983 / 0.983 / 0.984, IPPO 0.931 / 0.945 / 0.929, MAPPO 0.924 /
0.944 / 0.910. With 16 slots (8 envs, seed 0, 40 iterations) the gap was smaller (POCA 0.986,
IPPO 0.964), as the argument predicts: it grows with the number of agents per step. The budget
is equal env steps, not equal compute: given POCA's wall time (105 iterations, 45 s) IPPO reached
0.975 too (first >= 0.95 at iteration 44, POCA at 15-23 on seeds 0-4). Those IPPO and MAPPO runs
cut a leaver's return (``algo.leavers=absorbing``); with POCA's leaver rule (``group_value``, the
default) IPPO reaches 0.974 on seed 0, and POCA without its counterfactual baseline 0.977: the gap
is the leaver rule. The test asserts that (seeds 3, 4 with absorbing leavers: POCA 0.975 / 0.981,
IPPO 0.906 / 0.922, MAPPO 0.902 / 0.927). This test took 58 s and the whole
file 197 s (the coordination test 132 s) on the shared CPU.
"""

import statistics

import pytest

from merge_rl.composition import compose
from merge_rl.envs.synthetic import SyntheticCreditEnv, SyntheticMergeEnv
from merge_rl.training.loop import train

# the app's loop with the games' budgets; reward_scale 1 (the games' rewards are their own scale)
BUDGET = [
    "collector.frames_per_batch=1024",
    f"collector.total_frames={26 * 1024}",
    "algo.epochs=4",
    "algo.minibatch_size=512",
    "algo.lr=3e-3",
    "algo.max_grad_norm=1.0",
    "model.hidden=32",
    "model.heads=2",
    "algo.gamma=0.9",
    "algo.lmbda=0.9",
    "algo.entropy_coeff=0.01",
]
# the credit game: same as experiments/synthetic_credit.py's ENV and BUDGET
CREDIT_ENV = dict(num_envs=4, n_slots=32, horizon=32)
CREDIT_BUDGET = [
    "collector.frames_per_batch=128",
    f"collector.total_frames={30 * 128}",
    "algo.epochs=4",
    "algo.minibatch_size=64",
    "algo.lr=3e-3",
    "algo.max_grad_norm=1.0",
    "model.hidden=32",
    "model.heads=2",
    "algo.gamma=0.5",
    "algo.lmbda=0.5",
    "algo.entropy_coeff=0.01",
]
# one learner thread: the same float rounding, so the same outcome, on any number of CPUs
LOOP = ["collector.workers=1", "algo.reward_scale=1.0", "logger.checkpoint_every=1000", "learner_threads=1"]


def final(r: list[float]) -> float:
    return sum(r[-3:]) / 3


def best_window(r: list[float], width: int = 4) -> float:
    """The best mean of ``width`` consecutive iterations: when the coordination was first played,
    blind to the transient collapses after it."""
    return max(sum(r[i - width : i]) / width for i in range(width, len(r) + 1))


def train_synthetic(env_fn, algo: str, seed: int, budget: list[str], run_dir) -> list[float]:
    """Team reward per iteration of the training app's loop on a synthetic game."""
    cfg = compose([f"algo={algo}", f"seed={seed}", f"run_dir={run_dir}", *LOOP, *budget])
    return train(cfg, env_fn=env_fn)["history"]["team_reward"]


def run(algo: str, seed: int, run_dir) -> list[float]:
    return train_synthetic(lambda: SyntheticMergeEnv(32, 6, seed=seed), algo, seed, BUDGET, run_dir)


def run_credit(algo: str, seed: int, run_dir, *extra: str) -> list[float]:
    budget = [*CREDIT_BUDGET, *extra]
    return train_synthetic(lambda: SyntheticCreditEnv(**CREDIT_ENV, seed=seed), algo, seed, budget, run_dir)


@pytest.mark.slow
def test_poca_learns_the_coordination_game(tmp_path):
    runs = [run("poca", seed, tmp_path / str(seed)) for seed in (0, 1, 2)]
    best = [best_window(r) for r in runs]
    print(f"team reward (optimum 1.0), best 4 iterations of 26 per seed: POCA {', '.join(f'{b:.3f}' for b in best)}")
    assert all(r[0] < 0.5 for r in runs)  # each starts far from the optimum
    # median of 3 seeds: measured 0.891-0.908 for POCA, at most 0.831 for IPPO and 0.705 for MAPPO
    assert statistics.median(best) >= 0.86


@pytest.mark.slow
def test_on_the_credit_game_the_leaver_rule_not_the_counterfactual_baseline_makes_ippos_gap(tmp_path):
    poca = run_credit("poca", 0, tmp_path / "poca")
    no_baseline = run_credit("poca", 0, tmp_path / "no_baseline", "algo.advantage=group_value")
    ippo = run_credit("ippo", 0, tmp_path / "ippo")  # algo.leavers=group_value, POCA's rule
    absorbing = run_credit("ippo", 0, tmp_path / "absorbing", "algo.leavers=absorbing")
    print(
        f"credit game, team reward (optimum 1.0, gap-blind 0.5): POCA {final(poca):.3f}, POCA without "
        f"its counterfactual baseline {final(no_baseline):.3f}, IPPO {final(ippo):.3f}, IPPO with absorbing "
        f"leavers {final(absorbing):.3f}"
    )
    assert poca[0] < 0.6  # it starts near gap-blind play
    assert final(poca) >= 0.95  # measured 0.977
    assert final(no_baseline) >= 0.95  # measured 0.977: the baseline buys nothing here
    assert final(ippo) >= 0.95  # measured 0.974: with fair leavers IPPO learns the game too
    assert final(poca) - final(absorbing) >= 0.04  # measured 0.13: a leaver's cut return is the gap
