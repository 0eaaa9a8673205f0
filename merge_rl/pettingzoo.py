"""The merge env as a PettingZoo ``ParallelEnv``, for learners outside TorchRL.

A view, not a second simulation: every ``reset`` / ``step`` drives the same
:class:`~merge_rl.envs.merge_env.MergeEnv` with TensorDicts and translates its padded slots into
PettingZoo's per-agent dicts. Needs the ``pettingzoo`` extra (``pip install -e ".[pettingzoo]"``).

- Agents are the AVs by their SUMO ids (``av.17``): an AV is an agent from the decision step at
  which it takes a slot (it entered the controlled zone) until the step its slot is done (it left
  the zone), where it gets ``terminations[id] = True``; it never comes back (not even a vehicle
  that SUMO would teleport out of a jam and back into the zone: its new slot keeps). At the horizon
  (``env.episode_s``) every live agent gets ``truncations[id] = True`` and ``agents`` empties.
  AVs that find no free slot (``env.max_agents``) are left to SUMO's LC2013 and never become agents.
- Decision steps at which no AV holds a slot are advanced inside ``reset`` / ``step`` (no agent
  acts or earns a reward in them), so ``agents`` is empty only once the episode is over, as
  PettingZoo's loops (``while env.agents``) expect.
- ``possible_agents`` is fixed for the env's life, since TorchRL's ``PettingZooWrapper`` builds its
  groups from it once and PettingZoo's spaces are looked up by it: ``av.0 .. av.{B-1}``, a
  superset of the AV ids the generated route files can hold (ids number every vehicle of an
  episode, AVs and humans, in departure order; B bounds an episode's departures, see
  :func:`possible_avs`). With ``env.route_file``: the file's AV ids.
- Per step: ``rewards[id]`` is the slot's ``("agents","reward")``; ``infos[id]`` the step's
  ``"metrics"`` (:func:`~merge_rl.envs.merge_env.metrics_dict`, floats), the same for every agent.
- Actions: ``Discrete(n_actions)`` (``env.actions``); the observation's ``action_mask`` (int8)
  says which are legal, an illegal one is ignored by the env (as in TorchRL). A live agent with no
  action keeps (action 0); an action for an agent that is possible but not live is ignored (TorchRL's
  wrapper sends one for every agent of its groups); one for an id outside ``possible_agents`` or out
  of range raises ``ValueError``.
- ``reset(seed=s)`` seeds the episodes as ``MergeEnv.set_seed(s)`` does (the same seed gives the
  same traffic and observations) and every possible agent's spaces (so that the sampled actions of
  agents that join later repeat too); ``reset()`` goes on to the next episode seed.
- ``render_mode``: only ``None``. A frame would need a drawing of the road at each step; the
  headless picture is ``python -m merge_rl.replay gif=...`` and the live one sumo-gui
  (``env.backend=traci``).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from tensordict import TensorDictBase

try:
    import gymnasium
    from pettingzoo import ParallelEnv
except ImportError as e:  # an optional extra: say which
    raise ImportError(f"merge_rl.pettingzoo needs the pettingzoo extra: pip install -e '.[pettingzoo]' ({e})") from e

import merge_rl
from merge_rl.actions import IDLE
from merge_rl.envs.merge_env import MergeEnv, metrics_dict
from merge_rl.scenario import AV_PREFIX

__all__ = ["MergeParallelEnv", "parallel_env", "possible_avs", "torchrl_env"]

_OBS_KEYS = ("ego", "neighbours", "neighbour_mask", "action_mask")


def possible_avs(env: MergeEnv) -> list[str]:
    """Every AV id an episode of ``env`` can hold, in a fixed order.

    Generated demand: a vehicle's id numbers its departure among all of the episode's vehicles
    (:func:`~merge_rl.scenario.demand.write_routes`), and the departures are Poisson with a mean of
    at most ``flow * (1 + episode_jitter) * (1 + segment_jitter) * horizon / 3600``
    (:mod:`merge_rl.scenario.demand`); ``av.0 .. av.{B-1}`` with B that mean plus 10 standard
    deviations plus 10 leaves no practical chance of a larger episode (:class:`MergeParallelEnv`
    raises if one comes). ``env.route_file``: the AV ``<vehicle>`` / ``<trip>`` ids of the file;
    an AV ``<flow>`` is refused, as its vehicles' ids are not listed.
    """
    cfg = env.config
    if cfg.route_file:
        import xml.etree.ElementTree as ET

        root = ET.parse(cfg.route_file).getroot()
        flows = [f.get("id") for f in root.iter("flow") if (f.get("id") or "").startswith(AV_PREFIX)]
        if flows:
            raise ValueError(
                f"env.route_file={cfg.route_file!r} has AV flows {flows}: the PettingZoo view needs every AV id "
                "up front (possible_agents); write the AVs as <vehicle> or <trip> elements"
            )
        ids = [v.get("id") for tag in ("vehicle", "trip") for v in root.iter(tag)]
        return [i for i in ids if i and i.startswith(AV_PREFIX)]
    d = env.demand
    mean = d.flow_vph * (1 + d.episode_jitter) * (1 + d.segment_jitter) * d.horizon_s / 3600.0
    bound = math.ceil(mean + 10.0 * math.sqrt(mean) + 10.0)
    return [f"{AV_PREFIX}{n}" for n in range(bound)]


class MergeParallelEnv(ParallelEnv):
    """PettingZoo's parallel API over a :class:`~merge_rl.envs.merge_env.MergeEnv` (module docstring).

    ``pad_reset=True``: ``reset``'s observations and infos also hold every possible agent that is
    not live (the empty slot's observation), since TorchRL's ``PettingZooWrapper`` reads one of
    each agent of its groups at reset; leave it off for other learners, which take every key of
    reset's dicts for an acting agent.
    """

    metadata = {"render_modes": [], "name": "merge_rl_merge_v0", "is_parallelizable": True}

    def __init__(self, env: MergeEnv, render_mode: str | None = None, pad_reset: bool = False) -> None:
        if render_mode is not None:
            raise ValueError(
                f"render_mode={render_mode!r} is not supported (only None): for a headless picture use "
                "`python -m merge_rl.replay gif=out.gif`, for a live one sumo-gui (env.backend=traci)"
            )
        self.env = env
        self.render_mode = render_mode
        self.pad_reset = pad_reset
        self.possible_agents = possible_avs(env)
        self._possible = set(self.possible_agents)
        self.agents: list[str] = []
        self._slot_of: dict[str, int] = {}  # live agent -> its slot
        self._gone: set[str] = set()  # agents that left in this episode
        self.n_actions = len(env.actions)
        agents_spec = env.observation_spec["agents"]
        self._ego_shape = tuple(agents_spec["ego"].shape[1:])
        self._neigh_shape = tuple(agents_spec["neighbours"].shape[1:])
        self._n_neigh = int(agents_spec["neighbour_mask"].shape[-1])
        self._action_template = env.full_action_spec.zero()
        self._obs_spaces: dict[str, gymnasium.spaces.Dict] = {}
        self._act_spaces: dict[str, gymnasium.spaces.Discrete] = {}
        self._over = True  # no episode running: step() needs a reset() first

    # -- spaces: one object per agent (PettingZoo seeds them one by one) -------------------------
    def observation_space(self, agent: str) -> gymnasium.spaces.Dict:
        space = self._obs_spaces.get(agent)
        if space is None:
            self._check_known(agent)
            f32 = np.float32
            space = self._obs_spaces[agent] = gymnasium.spaces.Dict(
                {
                    "ego": gymnasium.spaces.Box(-np.inf, np.inf, self._ego_shape, f32),
                    "neighbours": gymnasium.spaces.Box(-np.inf, np.inf, self._neigh_shape, f32),
                    "neighbour_mask": gymnasium.spaces.MultiBinary(self._n_neigh),
                    "action_mask": gymnasium.spaces.MultiBinary(self.n_actions),
                }
            )
        return space

    def action_space(self, agent: str) -> gymnasium.spaces.Discrete:
        space = self._act_spaces.get(agent)
        if space is None:
            self._check_known(agent)
            space = self._act_spaces[agent] = gymnasium.spaces.Discrete(self.n_actions)
        return space

    def _seed_spaces(self, seed: int) -> None:
        """Seed every possible agent's spaces from ``seed`` and its index: agents join mid-episode,
        so seeding the spaces of the agents present at reset would leave the later ones' samples free."""
        states = np.random.SeedSequence(seed).generate_state(2 * len(self.possible_agents))
        for i, agent in enumerate(self.possible_agents):
            self.action_space(agent).seed(int(states[2 * i]))
            self.observation_space(agent).seed(int(states[2 * i + 1]))

    def _check_known(self, agent: str) -> None:
        if agent not in self._possible:
            raise ValueError(
                f"unknown agent {agent!r}: agents are the AV ids of possible_agents "
                f"({self.possible_agents[:3]} ... {len(self.possible_agents)} ids)"
            )

    # -- episode ---------------------------------------------------------------------------------
    def reset(self, seed: int | None = None, options: dict | None = None):
        """The first decision step at which an AV holds a slot: ``(observations, infos)``.

        ``options``: none are read (PettingZoo's signature); the scenario is the config's.
        """
        if seed is not None:
            self.env.set_seed(int(seed))
            self._seed_spaces(int(seed))
        self.env.reset()
        self._slot_of = {}
        self._gone = set()
        self.agents = []
        self._over = False
        nxt, _ = self._fast_forward()
        obs = self._observations(nxt, {a: self._slot_of[a] for a in self._arrivals()})
        if self.pad_reset:
            empty = self._empty_observation()
            obs = {a: obs[a] if a in obs else {k: v.copy() for k, v in empty.items()} for a in self.possible_agents}
        return obs, self._infos(nxt, obs)

    def step(self, actions: dict[str, Any]):
        """One decision step of every live agent (module docstring for missing / foreign actions)."""
        if self._over:
            raise RuntimeError("the episode is over (env.agents is empty): call reset() first")
        action = self._action_template.clone()
        slots = action.get(("agents", "action"))
        for agent, a in actions.items():
            if agent not in self._possible:
                self._check_known(agent)
            slot = self._slot_of.get(agent)
            if slot is None:
                continue  # possible, not live: TorchRL's wrapper acts for every agent of its groups
            a = int(np.asarray(a).reshape(()))
            if not 0 <= a < self.n_actions:
                raise ValueError(f"action {a} of agent {agent!r} is outside Discrete({self.n_actions})")
            slots[slot] = a
        acting = dict(self._slot_of)  # agent -> slot, before the step
        first = self._env_step(action)
        truncated = bool(first["truncated"])
        done = first.get(("agents", "done")).view(-1).tolist()
        reward = first.get(("agents", "reward")).view(-1).tolist()
        for agent, slot in acting.items():
            if done[slot]:
                del self._slot_of[agent]
                self._gone.add(agent)
        nxt = first
        if not truncated and not self._held():  # every agent left, none came: on to the next AV
            nxt, truncated = self._fast_forward()
        obs = self._observations(first, acting)
        rewards = {agent: float(reward[slot]) for agent, slot in acting.items()}
        terminations = {agent: bool(done[slot]) for agent, slot in acting.items()}
        if truncated:  # the horizon: AVs that took a slot at this very step never act
            self._over = True
            self._slot_of = {}
            self.agents = []
        else:
            new = self._arrivals()
            obs.update(self._observations(nxt, {a: self._slot_of[a] for a in new}))
            rewards.update(dict.fromkeys(new, 0.0))
            terminations.update(dict.fromkeys(new, False))
        truncations = dict.fromkeys(obs, truncated)
        return obs, rewards, terminations, truncations, self._infos(nxt, obs)

    def close(self) -> None:
        self.env.close(raise_if_closed=False)

    def render(self) -> None:
        gymnasium.logger.warn("render() without a render_mode: merge_rl's PettingZoo view renders nothing")

    # -- translation -------------------------------------------------------------------------------
    def _env_step(self, action: TensorDictBase) -> TensorDictBase:
        """One decision step of the TorchRL env on ``action`` (a copy of its zero action, filled): its ``"next"``."""
        return self.env.step(action).get("next")

    def _fast_forward(self) -> tuple[TensorDictBase, bool]:
        """Step with no agent acting until an AV holds a slot or the horizon comes."""
        while True:
            nxt = self._env_step(self._action_template.clone())
            truncated = bool(nxt["truncated"])
            if truncated or self._held():
                if truncated:
                    self._over = True
                return nxt, truncated

    def _held(self) -> list[tuple[int, str]]:
        """``(slot, AV)`` of the env's taken slots, less AVs that left before. A vehicle SUMO
        teleports out of a jam leaves the zone; should it land in the zone again (on the preset
        roads SUMO puts it downstream of it), the env gives it a new slot, but as an agent it stays
        gone (PettingZoo's agents never come back) and its slot keeps (action 0)."""
        return [(s, v) for s, v in self.env.slots.occupied() if v not in self._gone]

    def _arrivals(self) -> list[str]:
        """AVs that took a slot at this step, in slot order; they join ``agents``."""
        if self._over:
            return []
        new = [(s, v) for s, v in self._held() if v not in self._slot_of]
        for s, v in new:
            if v not in self._possible:
                raise RuntimeError(
                    f"AV {v!r} took a slot but is not in possible_agents ({len(self.possible_agents)} ids): "
                    "the episode has more vehicles than possible_avs() bounds"
                )
            self._slot_of[v] = s
        ids = [v for _, v in new]
        self.agents = [a for a in self.agents if a in self._slot_of] + ids
        return ids

    def _observations(self, nxt: TensorDictBase, slot_of: dict[str, int]) -> dict[str, dict[str, np.ndarray]]:
        """Each agent's row of ``nxt``'s slots (``slot_of``: agent -> slot). An agent whose slot is
        done at this step gets its slot's row as the env leaves it, empty: the vehicle left."""
        if not slot_of:
            return {}
        rows = self._rows(nxt)
        return {agent: {k: v[slot].copy() for k, v in rows.items()} for agent, slot in slot_of.items()}

    def _rows(self, nxt: TensorDictBase) -> dict[str, np.ndarray]:
        agents = nxt.get("agents")
        rows = {k: agents.get(k).numpy() for k in _OBS_KEYS}
        rows["neighbour_mask"] = rows["neighbour_mask"].astype(np.int8)
        rows["action_mask"] = rows["action_mask"].astype(np.int8)
        return rows

    def _empty_observation(self) -> dict[str, np.ndarray]:
        zero = self.env.observation_spec.zero()
        zero["agents", "action_mask"][:, IDLE] = True  # keep: the only action of an empty slot
        return {k: v[0] for k, v in self._rows(zero).items()}

    def _metrics(self, nxt: TensorDictBase) -> dict[str, float]:
        return {k: float(v) for k, v in metrics_dict(nxt.get("metrics")).items()}

    def _infos(self, nxt: TensorDictBase, agents) -> dict[str, dict[str, float]]:
        m = self._metrics(nxt)
        return {agent: dict(m) for agent in agents}


def parallel_env(
    overrides: list[str] | None = None, render_mode: str | None = None, pad_reset: bool = False
) -> MergeParallelEnv:
    """The merge env of ``conf/`` with command-line style ``overrides`` as a PettingZoo ``ParallelEnv``.

    ``parallel_env(["scenario=cooperative", "env.episode_s=60"])`` composes like
    :func:`merge_rl.make_env`; any road, scenario and action set the config allows.
    """
    return MergeParallelEnv(merge_rl.make_env(overrides), render_mode=render_mode, pad_reset=pad_reset)


def torchrl_env(overrides: list[str] | None = None, **kwargs):
    """The view wrapped back by TorchRL's ``PettingZooWrapper``, set for agents that come and go.

    One group ``"agents"`` over :func:`possible_avs` (``use_mask=True``: the ``mask`` says which
    are live), done only once every agent is (``done_on_any=False``; by default the wrapper would
    end the episode as soon as one agent, or one not arrived yet, is done), and reset padded
    (:class:`MergeParallelEnv`). ``kwargs`` go to the wrapper.
    """
    from torchrl.envs.libs.pettingzoo import PettingZooWrapper

    env = parallel_env(overrides, pad_reset=True)
    options = dict(group_map={"agents": list(env.possible_agents)}, use_mask=True, done_on_any=False)
    options.update(kwargs)
    return PettingZooWrapper(env, **options)
