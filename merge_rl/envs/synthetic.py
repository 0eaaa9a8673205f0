"""A synthetic cooperative "only one may go" merge game: pure torch, no SUMO, batched.

Same TensorDict key contract as :class:`~merge_rl.envs.MergeEnv` (``("agents", ego|neighbours|
neighbour_mask|mask|action|reward|done|terminated)`` and root ``done|terminated|truncated``), so
the same actor, critics and losses run on it; ``batch_size=[B]`` independent games step at once.

The game. ``N`` slots; each free slot receives a new agent with probability ``arrival_prob`` per
step (a slot freed at step ``t`` is empty in the observation of ``t+1`` and reusable from then
on, as in MergeEnv). Each agent draws a *ticket* ``u ~ U(0, 1)`` on arrival. Every present agent
picks 0 (wait) or 1 (go). If exactly one agent goes, it merges: team reward ``+1`` and that agent
leaves (``("agents","done")``). If two or more go they collide: ``-collision_penalty``, nobody
leaves. An agent that has been present ``max_wait`` steps without merging times out: it leaves
too and costs ``timeout_penalty`` each. Every present agent receives the same team reward (so the
group mean is the team reward). Episodes are truncated after ``horizon`` steps.

Observations (relative, like MergeEnv): each agent has a feature row ``f = (u, wait/max_wait,
z...)`` with ``z ~ N(0, 1)`` distractors fixed at arrival; ``ego = f[:ego_dim]``, and its
``K = N - 1`` neighbours are all the other slots with ``f_j - f_i`` (first ``neighbour_dim``
columns), masked where empty (``n_neighbours=K`` keeps only the ``K`` slots after ``i``, cyclically).

Optimum (for ``max_wait >= n_slots`` and ``ego_dim, neighbour_dim >= 2``). The decentralised
first-come-first-served rule "go iff no present neighbour has waited longer (ties: higher
ticket)" makes exactly one agent merge at every step with an agent present and never lets one
time out (an agent has at most ``N - 1`` agents ahead of it), the most reward a step can give:
team reward **1.0 per step with >= 1 present agent**. With ``timeout_penalty = 0`` the rule "go
iff my ticket is the highest" is optimal too. Uniformly random play with ``n`` present agents
earns ``n / 2^n`` per step before penalties. The shared reward makes agent ``i``'s credit noisy
(it depends on everyone's action), which the counterfactual baseline ``b_i(s, a_-i)`` of MA-POCA
removes; treating a leaver as absorbed (IPPO/MAPPO) also biases agents towards staying.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Categorical, Composite, Unbounded
from torchrl.envs import EnvBase


class SyntheticMergeEnv(EnvBase):
    """Batched "only one may go" game (module docstring) with ``n_slots`` padded agent slots."""

    batch_locked = True

    def __init__(
        self,
        num_envs: int = 16,
        n_slots: int = 6,
        *,
        ego_dim: int = 2,
        neighbour_dim: int = 2,
        horizon: int = 32,
        arrival_prob: float = 0.5,
        max_wait: int = 8,
        timeout_penalty: float = 1.0,
        collision_penalty: float = 0.0,
        n_neighbours: int | None = None,
        seed: int = 0,
        device: str = "cpu",
    ) -> None:
        if ego_dim < 1 or neighbour_dim < 1 or n_slots < 2:
            raise ValueError("need ego_dim >= 1, neighbour_dim >= 1 and n_slots >= 2")
        K = n_slots - 1 if n_neighbours is None else n_neighbours
        if not 1 <= K <= n_slots - 1:
            raise ValueError(f"need 1 <= n_neighbours <= n_slots - 1, got {n_neighbours}")
        super().__init__(device=device, batch_size=torch.Size([num_envs]))
        self.n_slots, self.horizon, self.arrival_prob = n_slots, horizon, arrival_prob
        self.max_wait, self.timeout_penalty, self.collision_penalty = max_wait, timeout_penalty, collision_penalty
        self.ego_dim, self.neighbour_dim = ego_dim, neighbour_dim
        self.feature_dim = max(ego_dim, neighbour_dim, 2)
        B, N = num_envs, n_slots
        # others[i] = agent i's neighbour rows: the K slots after i (cyclically), in slot order
        # (K = N - 1: all the slots j != i)
        self._others = torch.tensor(
            [sorted((i + d) % N for d in range(1, K + 1)) for i in range(N)], device=self.device
        )
        flag = dict(n=2, dtype=torch.bool)
        self.observation_spec = Composite(
            agents=Composite(
                ego=Unbounded((B, N, ego_dim)),
                neighbours=Unbounded((B, N, K, neighbour_dim)),
                neighbour_mask=Categorical(shape=(B, N, K), **flag),
                mask=Categorical(shape=(B, N), **flag),
                action_mask=Categorical(shape=(B, N, 2), **flag),
                shape=(B, N),
            ),
            shape=(B,),
        )
        self.action_spec = Composite(agents=Composite(action=Categorical(2, shape=(B, N)), shape=(B, N)), shape=(B,))
        self.reward_spec = Composite(agents=Composite(reward=Unbounded((B, N, 1)), shape=(B, N)), shape=(B,))
        self.done_spec = Composite(
            done=Categorical(shape=(B, 1), **flag),
            terminated=Categorical(shape=(B, 1), **flag),
            truncated=Categorical(shape=(B, 1), **flag),
            agents=Composite(
                done=Categorical(shape=(B, N, 1), **flag),
                terminated=Categorical(shape=(B, N, 1), **flag),
                shape=(B, N),
            ),
            shape=(B,),
        )
        z = lambda *s, dtype=torch.bool: torch.zeros(B, *s, dtype=dtype, device=self.device)  # noqa: E731
        self._present = z(N)  # an agent holds the slot
        self._wait, self._t = z(N, dtype=torch.long), z(dtype=torch.long)
        self._features = z(N, self.feature_dim, dtype=torch.float32)
        self._set_seed(seed)

    def _set_seed(self, seed: int | None) -> None:
        self._rng = torch.Generator(device=self.device).manual_seed(int(seed or 0))

    def _rand(self, *shape) -> torch.Tensor:
        return torch.rand(self.batch_size + shape, generator=self._rng, device=self.device)

    def _arrive(self, where: torch.Tensor) -> None:
        """New agents in the slots ``where`` ``[B, N]`` (bool)."""
        f = torch.randn(self.batch_size + (self.n_slots, self.feature_dim), generator=self._rng, device=self.device)
        f[..., 0], f[..., 1] = self._rand(self.n_slots), 0.0
        self._features = torch.where(where.unsqueeze(-1), f, self._features)
        self._wait = torch.where(where, 0, self._wait)
        self._present = self._present | where

    def _observe(self) -> TensorDict:
        present, f = self._present, self._features.clone()
        f[..., 1] = self._wait / self.max_wait
        f = torch.where(present.unsqueeze(-1), f, 0)
        rel = f[:, self._others] - f.unsqueeze(-2)  # [B, N, K, D]
        nmask = present[:, self._others] & present.unsqueeze(-1)
        rel = torch.where(nmask.unsqueeze(-1), rel, 0)
        B, N = self.batch_size[0], self.n_slots
        return TensorDict(
            {
                "ego": f[..., : self.ego_dim],
                "neighbours": rel[..., : self.neighbour_dim],
                "neighbour_mask": nmask,
                "mask": present.clone(),
                # both actions legal for a present agent, only "wait" in an empty slot
                "action_mask": torch.stack([torch.ones_like(present), present], -1),
            },
            batch_size=(B, N),
            device=self.device,
        )

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        reset = None if tensordict is None else tensordict.get("_reset", None)
        reset = torch.ones(self.batch_size, dtype=torch.bool, device=self.device) if reset is None else reset.view(-1)
        r = reset.unsqueeze(-1)
        self._present = self._present & ~r
        self._t = torch.where(reset, 0, self._t)
        self._arrive(r & (self._rand(self.n_slots) < self.arrival_prob))
        false = torch.zeros(self.batch_size + (1,), dtype=torch.bool, device=self.device)
        agents = self._observe()
        agents.update(
            {"done": agents["mask"].unsqueeze(-1) & False, "terminated": agents["mask"].unsqueeze(-1) & False}
        )
        return TensorDict(
            {"agents": agents, "done": false, "terminated": false.clone(), "truncated": false.clone()},
            batch_size=self.batch_size,
            device=self.device,
        )

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        present = self._present
        go = tensordict.get(("agents", "action")).bool() & present
        n_go = go.sum(-1, keepdim=True)
        self._wait = self._wait + present.long()
        merged = go & (n_go == 1)
        timed_out = present & ~merged & (self._wait >= self.max_wait)
        team = (
            (n_go == 1).float()
            - self.collision_penalty * (n_go >= 2).float()
            - self.timeout_penalty * timed_out.sum(-1, keepdim=True)
        )  # [B, 1]
        return self._end_step(present, team, merged | timed_out)

    def _end_step(self, present: torch.Tensor, team: torch.Tensor, leaving: torch.Tensor) -> TensorDictBase:
        """The rest of a step, the same in every game: the agents ``present`` ``[B, N]`` at it get the
        ``team`` reward ``[B, 1]``, the ``leaving`` ones ``[B, N]`` go, new agents arrive in the slots
        empty during it (a leaver's slot waits one step), and the next step's observation."""
        reward = torch.where(present, team, 0.0).unsqueeze(-1)
        self._present = present & ~leaving
        self._arrive(~present & (self._rand(self.n_slots) < self.arrival_prob))
        self._t = self._t + 1
        done = (self._t >= self.horizon).unsqueeze(-1)
        agents = self._observe()
        agents.update({"reward": reward, "done": leaving.unsqueeze(-1), "terminated": leaving.unsqueeze(-1).clone()})
        return TensorDict(
            {"agents": agents, "done": done, "terminated": torch.zeros_like(done), "truncated": done.clone()},
            batch_size=self.batch_size,
            device=self.device,
        )


class SyntheticCreditEnv(SyntheticMergeEnv):
    """Batched "read your own gap" game, where credit assignment from a shared reward is the
    bottleneck. Same key contract and slot mechanics as :class:`SyntheticMergeEnv`.

    The game. ``N = n_slots`` padded slots; each free slot receives a new agent with probability
    ``arrival_prob`` per step (a slot freed at ``t`` is empty at ``t+1``, as in MergeEnv). At every
    step each present agent sees a fresh *gap* ``u ~ U(0, 1)`` (feature 0; feature 1 is its age
    ``steps present / horizon``, the rest ``N(0, 1)`` distractors fixed at arrival) and picks 0
    (wait) or 1 (go). Its *contribution* is ``c_i = 1`` if its action matches its gap
    (go iff ``u > 0.5``), else 0. After acting, each agent leaves with probability ``leave_prob``
    (``("agents","done")``), independently of everything else. Every present agent receives the
    same team reward ``r = mean_{j present} c_j`` and never its own ``c_i``. Episodes are
    truncated after ``horizon`` steps.

    Optimum and baselines (derived, any ``ego_dim >= 1``). Actions affect neither the future
    gaps nor the arrivals/departures, so a policy is optimal iff it maximises every step's
    reward: "go iff ``u > 0.5``" makes every ``c_j = 1``, i.e. team reward **exactly 1.0 per
    step with >= 1 present agent** (the maximum). A gap-blind policy, whose action is independent
    of the agent's own ``u`` (uniformly random, always go, always wait, any function of age and
    distractors; not of the neighbour rows, which hold ``u_j - u_i``), has ``E[c_j] = 1/2`` for
    every agent, so its expected team reward is **0.5** per busy step (for uniform play the
    step's reward is ``Binomial(n, 1/2) / n``).

    Observations as in :class:`SyntheticMergeEnv`, but by default each agent sees only
    ``n_neighbours=3`` neighbours (the slots after its own): they are irrelevant to the optimum
    and a small ``K`` keeps the attention encoders cheap with many slots.

    Why the counterfactual baseline matters. With a shared mean reward, agent ``i``'s one-step
    return is ``r = c_i / n + sum_{j != i} c_j / n``. Its own action moves only the first term
    (by at most ``1/n``); the other ``n - 1`` terms are noise from the others' stochastic
    actions. For others playing right with probability ``p`` the two terms have variances
    ``p(1-p) / n^2`` and ``(n-1) p(1-p) / n^2``: a per-agent value ``V_i(o_i)`` (IPPO) or a
    centralised ``V(o_1..o_n)`` (MAPPO) sees no actions and keeps all of it, so their advantage
    correlates with agent ``i``'s own credit only by about ``1 / sqrt(n)``. MA-POCA's
    ``b_i(o_i, {(o_j, a_j)}_{j != i})`` sees the others' actions: an exact baseline is
    ``(E_{a_i}[c_i] + sum_{j != i} c_j) / n``, leaving agent ``i``'s own ``(c_i - E[c_i]) / n``
    (the difference-reward credit; plus the noise of future steps, small for a small
    ``gamma``). With a policy shared by all agents the others' noise still averages out over a
    batch, so IPPO/MAPPO learn too, only more slowly, and the more agents act per step (and the
    fewer steps per batch), the slower: use many slots (e.g. ``n_slots=32``, about 26 present
    at ``arrival_prob=0.5, leave_prob=0.1``) and small batches to make the credit the
    bottleneck.
    """

    def __init__(
        self,
        num_envs: int = 16,
        n_slots: int = 16,
        *,
        horizon: int = 32,
        leave_prob: float = 0.1,
        n_neighbours: int | None = 3,
        **kwargs,
    ) -> None:
        """``kwargs``: the other arguments of :class:`SyntheticMergeEnv` (``ego_dim``, ``neighbour_dim``,
        ``arrival_prob``, ``seed``, ``device``), with its defaults; nobody here times out or collides."""
        # age is stored in the parent's ``_wait`` and observed as ``wait / max_wait``
        super().__init__(
            num_envs,
            n_slots,
            horizon=horizon,
            max_wait=horizon,
            timeout_penalty=0.0,
            collision_penalty=0.0,
            n_neighbours=n_neighbours,
            **kwargs,
        )
        self.leave_prob = leave_prob

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        present = self._present
        go = tensordict.get(("agents", "action")).bool()
        correct = present & (go == (self._features[..., 0] > 0.5))
        n = present.sum(-1, keepdim=True)
        team = correct.sum(-1, keepdim=True) / n.clamp_min(1)  # [B, 1]
        self._wait = self._wait + present.long()
        leaving = present & (self._rand(self.n_slots) < self.leave_prob)
        self._features[..., 0] = self._rand(self.n_slots)  # fresh gaps for the agents that stay
        return self._end_step(present, team, leaving)
