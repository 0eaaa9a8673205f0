"""End-to-end learning on the two synthetic games of merge_rl.envs.synthetic (pure torch, no SUMO).

1. The "only one may go" game (SyntheticMergeEnv). The optimum is a team reward of 1.0 per step
with an agent present (first-come-first-served); random play earns about 0.2 and a ticket-blind
policy that only lowers its go-probability plateaus near 0.4. Budget: 48 iterations x 1024 env
steps (32 envs x 32 steps, 6 slots), 4 epochs of 512-step minibatches, Adam 3e-3, hidden 32,
gamma 0.9, lambda 0.9, entropy 0.01. Measured (shared, loaded 2-core CPU; "final" = mean team
reward of the last 3 iterations): with timeout_penalty=1, max_wait=8 POCA reached 0.922 and
0.916 (seeds 0, 1) after 48 iterations; after 40 iterations POCA 0.873 / 0.915 vs IPPO 0.919 /
0.857 (seeds 0, 1, before a one-step slot-reuse fix). Without the timeout penalty both plateau
near 0.4 for a seed-dependent time; after 40-48 iterations POCA 0.92 / 0.90 / 0.88 / 0.82 vs
IPPO 0.82 / 0.83 / 0.82 / 0.91 (seeds 0-3). POCA's advantage is not visible on this game, so
only POCA is trained here: on seed 1 it reached 0.861 in one later run and 0.969 in the next
(about 65 s; the game's dynamics were checked bit-identical to the version that gave 0.916 above,
so the spread comes from elsewhere); the test asserts 0.8, twice the ticket-blind plateau.

2. The credit-assignment game (SyntheticCreditEnv: 32 slots, about 26 agents present, arriving
and leaving; each agent should go iff its own gap is open; shared team reward = the fraction of
present agents that chose right). Optimum exactly 1.0 per busy step, any gap-blind policy 0.5
(both derived in the env's docstring). The shared reward buries agent i's own effect (1/n) under
the other n - 1 agents' stochastic actions; MA-POCA's baseline b_i sees those actions and
removes them, IPPO's V_i(o_i) and MAPPO's V(o_1..o_n) do not. Budget: 30 iterations x 128 env
steps (4 envs x 32 steps = 3840 steps, about 100k agent-steps), 4 epochs of 64-step minibatches,
Adam 3e-3, grad clip 1, hidden 32, heads 2, gamma 0.5, lambda 0.5, entropy 0.01 (the defaults of
benchmarks/synthetic_credit.py; its table is benchmarks/results/synthetic_credit.md). Measured
(same loaded CPU, final team reward after 30 iterations, seeds 0 / 1 / 2):

    POCA   0.972 / 0.978 / 0.973   (about 45-50 s a run)
    IPPO   0.901 / 0.898 / 0.902   (about 14 s)
    MAPPO  0.901 / 0.917 / 0.847   (about 16 s)

and after 40 iterations POCA 0.983 / 0.983 / 0.984, IPPO 0.931 / 0.945 / 0.929, MAPPO 0.924 /
0.944 / 0.910. With 16 slots (8 envs, seed 0, 40 iterations) the gap was smaller (POCA 0.986,
IPPO 0.964), as the argument predicts: it grows with the number of agents per step. The budget
is equal env steps, not equal compute: given POCA's wall time (105 iterations, 45 s) IPPO reached
0.975 too (first >= 0.95 at iteration 44, POCA at 15-23 on seeds 0-4). The test
asserts POCA's optimum (margin 0.05) and a gap of at least 0.04 over IPPO on seed 0 (seeds 3, 4:
POCA 0.975 / 0.981, IPPO 0.906 / 0.922, MAPPO 0.902 / 0.927). This test took 61 s and the whole
file 133 s on the loaded CPU.
"""
import pytest

from merge_rl.config import compose
from merge_rl.envs.synthetic import SyntheticCreditEnv, SyntheticMergeEnv
from merge_rl.training.loop import train

# the app's loop with the games' budgets; reward_scale 1 (the games' rewards are their own scale)
BUDGET = ["collector.frames_per_batch=1024", f"collector.total_frames={48 * 1024}", "algo.epochs=4",
          "algo.minibatch_size=512", "algo.lr=3e-3", "algo.max_grad_norm=1.0", "model.hidden=32", "model.heads=2",
          "algo.gamma=0.9", "algo.lmbda=0.9", "algo.entropy_coeff=0.01"]
# the credit game: same as benchmarks/synthetic_credit.py's ENV and OVERRIDES
CREDIT_ENV = dict(num_envs=4, n_slots=32, horizon=32)
CREDIT_BUDGET = ["collector.frames_per_batch=128", f"collector.total_frames={30 * 128}", "algo.epochs=4",
                 "algo.minibatch_size=64", "algo.lr=3e-3", "algo.max_grad_norm=1.0", "model.hidden=32",
                 "model.heads=2", "algo.gamma=0.5", "algo.lmbda=0.5", "algo.entropy_coeff=0.01"]
# one learner thread: the same float rounding, so the same outcome, on any number of CPUs
LOOP = ["collector.workers=1", "algo.reward_scale=1.0", "logger.checkpoint_every=1000", "learner_threads=1"]


def final(r: list[float]) -> float:
    return sum(r[-3:]) / 3


def train_synthetic(env_fn, algo: str, seed: int, budget: list[str], run_dir) -> list[float]:
    """Team reward per iteration of the training app's loop on a synthetic game."""
    cfg = compose([f"algo={algo}", f"seed={seed}", f"run_dir={run_dir}", *LOOP, *budget])
    return train(cfg, env_fn=env_fn)["history"]["team_reward"]


def run(algo: str, seed: int, run_dir) -> list[float]:
    return train_synthetic(lambda: SyntheticMergeEnv(32, 6, seed=seed), algo, seed, BUDGET, run_dir)


def run_credit(algo: str, seed: int, run_dir) -> list[float]:
    return train_synthetic(lambda: SyntheticCreditEnv(**CREDIT_ENV, seed=seed), algo, seed, CREDIT_BUDGET, run_dir)


@pytest.mark.slow
def test_poca_learns_the_coordination_game(tmp_path):
    poca = run("poca", 1, tmp_path)
    print(f"team reward (optimum 1.0): POCA {final(poca):.3f}")
    assert poca[0] < 0.5  # it starts far from the optimum
    # twice the ticket-blind plateau (0.4); measured 0.861, 0.916 and 0.969 on this seed: float results vary
    # with the CPU and library build, so the margin is not set at the measured value
    assert final(poca) >= 0.8


@pytest.mark.slow
def test_poca_needs_its_counterfactual_baseline_on_the_credit_game(tmp_path):
    poca = run_credit("poca", 0, tmp_path / "poca")
    ippo = run_credit("ippo", 0, tmp_path / "ippo")
    print(f"credit game, team reward (optimum 1.0, gap-blind 0.5): POCA {final(poca):.3f}, IPPO {final(ippo):.3f}")
    assert poca[0] < 0.6  # it starts near gap-blind play
    assert final(poca) >= 0.95
    assert final(poca) - final(ippo) >= 0.04  # measured 0.07-0.08 on seeds 0-2 at this budget
