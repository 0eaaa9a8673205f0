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
import torch

from merge_rl.envs.synthetic import SyntheticCreditEnv, SyntheticMergeEnv
from merge_rl.learn import make_actor_and_loss, train_on_env

BUDGET = dict(frames_per_batch=1024, total_frames=48 * 1024, epochs=4, minibatch_size=512, lr=3e-3,
              max_grad_norm=1.0)
# the credit game: same as benchmarks/synthetic_credit.py's ENV, MODEL and BUDGET
CREDIT_ENV = dict(num_envs=4, n_slots=32, horizon=32)
CREDIT_MODEL = dict(hidden=32, heads=2, gamma=0.5, lmbda=0.5, entropy_coeff=0.01)
CREDIT_BUDGET = dict(frames_per_batch=128, total_frames=30 * 128, epochs=4, minibatch_size=64, lr=3e-3,
                     max_grad_norm=1.0)


def final(r: list[float]) -> float:
    return sum(r[-3:]) / 3


def run(algo: str, seed: int) -> list[float]:
    torch.set_num_threads(1)  # tiny tensors: intra-op threads only contend with other processes
    torch.manual_seed(seed)
    env = SyntheticMergeEnv(32, 6, seed=seed)
    actor, loss = make_actor_and_loss(env, algo, hidden=32, heads=2, gamma=0.9, lmbda=0.9, entropy_coeff=0.01)
    return train_on_env(env, loss, actor, seed=seed, **BUDGET)["team_reward"]


def run_credit(algo: str, seed: int) -> list[float]:
    torch.set_num_threads(1)
    torch.manual_seed(seed)
    env = SyntheticCreditEnv(**CREDIT_ENV, seed=seed)
    actor, loss = make_actor_and_loss(env, algo, **CREDIT_MODEL)
    return train_on_env(env, loss, actor, seed=seed, **CREDIT_BUDGET)["team_reward"]


@pytest.mark.slow
def test_poca_learns_the_coordination_game():
    poca = run("poca", seed=1)
    print(f"team reward (optimum 1.0): POCA {final(poca):.3f}")
    assert poca[0] < 0.5  # it starts far from the optimum
    # twice the ticket-blind plateau (0.4); measured 0.861, 0.916 and 0.969 on this seed: float results vary
    # with the CPU and library build, so the margin is not set at the measured value
    assert final(poca) >= 0.8


@pytest.mark.slow
def test_poca_needs_its_counterfactual_baseline_on_the_credit_game():
    poca = run_credit("poca", seed=0)
    ippo = run_credit("ippo", seed=0)
    print(f"credit game, team reward (optimum 1.0, gap-blind 0.5): POCA {final(poca):.3f}, IPPO {final(ippo):.3f}")
    assert poca[0] < 0.6  # it starts near gap-blind play
    assert final(poca) >= 0.95
    assert final(poca) - final(ippo) >= 0.04  # measured 0.07-0.08 on seeds 0-2 at this budget
