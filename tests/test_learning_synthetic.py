"""End-to-end learning on the synthetic "only one may go" game (merge_rl.envs.synthetic).

The optimum is a team reward of 1.0 per step with an agent present (first-come-first-served);
random play earns about 0.2 and a ticket-blind policy that only lowers its go-probability
plateaus near 0.4. Budget: 48 iterations x 1024 env steps (32 envs x 32 steps, 6 slots), 4 epochs
of 512-step minibatches, Adam 3e-3, hidden 32, gamma 0.9, lambda 0.9, entropy 0.01.

Measured while writing this (shared, loaded 2-core CPU; "final" = mean team reward of the last
3 iterations): on this game (timeout_penalty=1, max_wait=8) POCA reached 0.922 and 0.916 (seeds
0, 1) after 48 iterations; after 40 iterations POCA 0.873 / 0.915 vs IPPO 0.919 / 0.857 (seeds
0, 1, before a one-step slot-reuse fix). Without the timeout penalty (a pure symmetry-breaking
game) both plateau near 0.4 for a seed-dependent time; after 40-48 iterations POCA 0.92 / 0.90 /
0.88 / 0.82 vs IPPO 0.82 / 0.83 / 0.82 / 0.91 (seeds 0-3). So POCA's advantage is NOT clearly
visible on this budget; IPPO is only printed, the assertion is on POCA (one fixed seed, margin
below the optimum). One POCA run is about 1 s per iteration on an idle 2-core CPU, so the test
(POCA + IPPO) takes well over 30 s: marked slow.
"""
import pytest
import torch

from merge_rl.envs.synthetic import SyntheticMergeEnv
from merge_rl.learn import make_actor_and_loss, train_on_env

BUDGET = dict(frames_per_batch=1024, total_frames=48 * 1024, epochs=4, minibatch_size=512, lr=3e-3,
              max_grad_norm=1.0)


def run(algo: str, seed: int) -> list[float]:
    torch.set_num_threads(1)  # tiny tensors: intra-op threads only contend with other processes
    torch.manual_seed(seed)
    env = SyntheticMergeEnv(32, 6, seed=seed)
    actor, loss = make_actor_and_loss(env, algo, hidden=32, heads=2, gamma=0.9, lmbda=0.9, entropy_coeff=0.01)
    return train_on_env(env, loss, actor, seed=seed, **BUDGET)["team_reward"]


@pytest.mark.slow
def test_poca_learns_the_coordination_game_and_ippo_is_recorded():
    poca = run("poca", seed=1)
    ippo = run("ippo", seed=1)
    final = lambda r: sum(r[-3:]) / 3  # noqa: E731
    print(f"team reward (optimum 1.0): POCA {final(poca):.3f}, IPPO {final(ippo):.3f}")
    assert poca[0] < 0.5  # it starts far from the optimum
    assert final(poca) >= 0.85
