"""Reinforcement-learning environments over a CityFlow config, run by ``fuzzylight.Engine``
(needs the ``envs`` extra: numpy, gymnasium, pettingzoo).

* :class:`ParallelEnv` — PettingZoo's ``ParallelEnv``: one agent per signalised intersection
  (its id is the agent's name).
* :class:`GymEnv` — Gymnasium's ``Env`` over the whole network: a ``MultiDiscrete`` action,
  one phase per intersection.

Both step by the reference protocol (CITYFLOW_MODEL.md, "Reference protocol"): a decision
every ``decision_seconds`` (15); before the first step every intersection shows its first
green; a change of green runs the intersection's clearance (the benchmark's 5 s of phase 0)
and then the new green for the rest of the interval, a keep runs the green on. An action is
an index into the intersection's green phases (``signal(agent)["greens"]``; on the benchmark
0..3 are the roadnet's phases 1..4).

Observation of an intersection (``float32``): the waiting (speed < 0.1 m/s) and the running
(the rest) vehicle counts of its entering lanes, then the same of its exiting lanes (the
lane orders of ``signal(agent)["entering"]`` and ``["exiting"]``), then a one-hot of its
current green. Reward: minus the waiting vehicles on its entering lanes after the interval.
An episode ends (truncation) at ``episode_seconds`` (3600).

``info`` holds ``time`` and, at the end of an episode, ``metrics`` (``Engine.metrics()``:
log-ATT, engine ATT, …).
"""

from __future__ import annotations

import gymnasium
import numpy as np
import pettingzoo

from ._native import Engine

__all__ = ["ParallelEnv", "GymEnv", "Protocol", "observation_size", "COUNT_HIGH"]

# The observation space's upper bound: more vehicles than any lane holds (a 10 km lane of
# 1 m vehicles); the one-hot entries are 0 or 1.
COUNT_HIGH = 10_000.0


class Protocol:
    """The reference signal protocol over an engine with ``rlTrafficLight: true``.

    Per intersection it keeps the current green, the requested one and the clearance in
    progress; :meth:`before_step` sets the phase each step shows through ``set_tl_phase``.
    """

    def __init__(self, engine: Engine, signals: list[dict]):
        self.engine = engine
        self.signals = signals
        self.ids = [s["id"] for s in signals]
        self.greens = [list(s["greens"]) for s in signals]
        self.clearance = [
            {int(g): [tuple(st) for st in stages] for g, stages in s["clearance"].items()}
            for s in signals
        ]
        self.start()

    def start(self) -> None:
        """Every intersection to its first green (before the first step)."""
        n = len(self.signals)
        self.current = [g[0] for g in self.greens]
        self.requested = list(self.current)
        self.stage = [-1] * n  # -1: no clearance running
        self.stage_steps = [0] * n
        for k in range(n):
            self.engine.set_tl_phase(self.ids[k], self.current[k])

    def request(self, k: int, green: int) -> None:
        self.requested[k] = green

    def before_step(self) -> None:
        eng = self.engine
        for k in range(len(self.ids)):
            stage = self.stage[k]
            if stage < 0:
                if self.requested[k] == self.current[k]:
                    continue
                stages = self.clearance[k].get(self.current[k], [])
                if not stages:
                    self.current[k] = self.requested[k]
                    eng.set_tl_phase(self.ids[k], self.current[k])
                    continue
                self.stage[k] = 0
                self.stage_steps[k] = 0
                eng.set_tl_phase(self.ids[k], stages[0][0])
                continue
            stages = self.clearance[k][self.current[k]]
            if self.stage_steps[k] < stages[stage][1]:
                continue
            stage += 1
            if stage == len(stages):
                self.stage[k] = -1
                self.current[k] = self.requested[k]
                eng.set_tl_phase(self.ids[k], self.current[k])
            else:
                self.stage[k] = stage
                self.stage_steps[k] = 0
                eng.set_tl_phase(self.ids[k], stages[stage][0])

    def after_step(self) -> None:
        for k in range(len(self.ids)):
            if self.stage[k] >= 0:
                self.stage_steps[k] += 1

    def run(self, steps: int) -> None:
        """``steps`` engine steps under the protocol."""
        eng = self.engine
        for _ in range(steps):
            self.before_step()
            eng.next_step()
            self.after_step()


def observation_size(signal: dict) -> int:
    """Length of an intersection's observation."""
    return 2 * len(signal["entering"]) + 2 * len(signal["exiting"]) + len(signal["greens"])


class _Core:
    """What both environments share: the engine, the protocol, observations and rewards."""

    def __init__(self, config_file, decision_seconds, episode_seconds, thread_num):
        self.engine = Engine(str(config_file), thread_num)
        self.signal_list = self.engine.signals()
        if not self.signal_list:
            raise ValueError(f"{config_file}: the roadnet has no signalised intersection to control")
        if decision_seconds <= 0 or episode_seconds <= 0:
            raise ValueError("decision_seconds and episode_seconds must be positive")
        self.decision_seconds = float(decision_seconds)
        self.episode_seconds = float(episode_seconds)
        # the engine's step length: the time one next_step advances
        t0 = self.engine.get_current_time()
        probe = self.engine.snapshot()
        self.engine.next_step()
        self.interval = self.engine.get_current_time() - t0
        self.engine.load(probe)
        self.decision_steps = max(1, round(self.decision_seconds / self.interval))
        self.protocol = Protocol(self.engine, self.signal_list)

    def reset(self, seed):
        if seed is None:
            self.engine.reset(seed=True)
        else:
            self.engine.reset()
            self.engine.set_random_seed(int(seed))
        self.protocol.start()

    def act(self, k: int, action) -> None:
        greens = self.protocol.greens[k]
        a = int(action)
        if not 0 <= a < len(greens):
            raise ValueError(
                f"action {action!r} for intersection {self.protocol.ids[k]!r}: "
                f"expected 0..{len(greens) - 1} (an index into its greens {greens})"
            )
        self.protocol.request(k, greens[a])

    def advance(self) -> bool:
        """Runs one decision interval; true when the episode is over."""
        self.protocol.run(self.decision_steps)
        return self.engine.get_current_time() >= self.episode_seconds - 1e-9

    def observe(self):
        counts = self.engine.get_lane_vehicle_count()
        waiting = self.engine.get_lane_waiting_vehicle_count()
        obs, rewards = [], []
        for k, s in enumerate(self.signal_list):
            w_in = [waiting[lane] for lane in s["entering"]]
            r_in = [counts[lane] - waiting[lane] for lane in s["entering"]]
            w_out = [waiting[lane] for lane in s["exiting"]]
            r_out = [counts[lane] - waiting[lane] for lane in s["exiting"]]
            phase = [0.0] * len(s["greens"])
            phase[s["greens"].index(self.protocol.current[k])] = 1.0
            obs.append(np.asarray(w_in + r_in + w_out + r_out + phase, dtype=np.float32))
            rewards.append(-float(sum(w_in)))
        return obs, rewards


class ParallelEnv(pettingzoo.ParallelEnv):
    """PettingZoo ``ParallelEnv``: one agent per signalised intersection.

    ``ParallelEnv(config_file, decision_seconds=15, episode_seconds=3600, thread_num=1)``;
    ``config_file`` is a CityFlow config with ``rlTrafficLight: true``.
    """

    metadata = {"name": "fuzzylight_parallel_v0", "render_modes": [], "is_parallelizable": True}
    render_mode = None

    def __init__(self, config_file, decision_seconds=15, episode_seconds=3600, thread_num=1):
        spaces = gymnasium.spaces
        self._core = _Core(config_file, decision_seconds, episode_seconds, thread_num)
        self.possible_agents = [s["id"] for s in self._core.signal_list]
        self.agents = []
        self._index = {a: k for k, a in enumerate(self.possible_agents)}
        self._obs_spaces = {
            a: spaces.Box(0.0, COUNT_HIGH, (observation_size(s),), np.float32)
            for a, s in zip(self.possible_agents, self._core.signal_list)
        }
        self._act_spaces = {
            a: spaces.Discrete(len(s["greens"]))
            for a, s in zip(self.possible_agents, self._core.signal_list)
        }

    @property
    def engine(self) -> Engine:
        """The engine (CityFlow's API) under the environment."""
        return self._core.engine

    def signal(self, agent: str) -> dict:
        """The agent's intersection (``Engine.signals()``' entry)."""
        return self._core.signal_list[self._index[agent]]

    def observation_space(self, agent):
        return self._obs_spaces[agent]

    def action_space(self, agent):
        return self._act_spaces[agent]

    def _observations(self):
        obs, rewards = self._core.observe()
        return (
            {a: obs[k] for k, a in enumerate(self.possible_agents)},
            {a: rewards[k] for k, a in enumerate(self.possible_agents)},
        )

    def reset(self, seed=None, options=None):
        self._core.reset(seed)
        self.agents = list(self.possible_agents)
        obs, _ = self._observations()
        t = self._core.engine.get_current_time()
        return obs, {a: {"time": t} for a in self.agents}

    def step(self, actions):
        if not self.agents:
            raise RuntimeError("step() after the episode ended: call reset()")
        for a, action in actions.items():
            if a not in self._index:
                raise ValueError(f"unknown agent {a!r}")
            self._core.act(self._index[a], action)
        done = self._core.advance()
        obs, rewards = self._observations()
        t = self._core.engine.get_current_time()
        info = {"time": t}
        if done:
            info["metrics"] = self._core.engine.metrics()
        agents = self.agents
        terminations = {a: False for a in agents}
        truncations = {a: done for a in agents}
        infos = {a: dict(info) for a in agents}
        obs = {a: obs[a] for a in agents}
        rewards = {a: rewards[a] for a in agents}
        if done:
            self.agents = []
        return obs, rewards, terminations, truncations, infos

    def state(self):
        return np.concatenate(self._core.observe()[0])

    def close(self):
        pass


class GymEnv(gymnasium.Env):
    """Gymnasium ``Env`` over the whole network: ``MultiDiscrete`` actions (one green index
    per signalised intersection, in ``signals`` order), the intersections' observations
    concatenated, the reward their sum.

    ``GymEnv(config_file, decision_seconds=15, episode_seconds=3600, thread_num=1)``.
    """

    metadata = {"render_modes": []}
    render_mode = None

    def __init__(self, config_file, decision_seconds=15, episode_seconds=3600, thread_num=1):
        spaces = gymnasium.spaces
        self._core = _Core(config_file, decision_seconds, episode_seconds, thread_num)
        self.signals = self._core.signal_list
        size = sum(observation_size(s) for s in self.signals)
        self.observation_space = spaces.Box(0.0, COUNT_HIGH, (size,), np.float32)
        self.action_space = spaces.MultiDiscrete([len(s["greens"]) for s in self.signals])

    @property
    def engine(self) -> Engine:
        """The engine (CityFlow's API) under the environment."""
        return self._core.engine

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._core.reset(seed)
        obs, _ = self._core.observe()
        return np.concatenate(obs), {"time": self._core.engine.get_current_time()}

    def step(self, action):
        action = np.asarray(action)
        if action.shape != (len(self.signals),):
            raise ValueError(
                f"action of shape {action.shape}: expected ({len(self.signals)},), one green "
                "index per intersection"
            )
        for k, a in enumerate(action):
            self._core.act(k, a)
        done = self._core.advance()
        obs, rewards = self._core.observe()
        info = {"time": self._core.engine.get_current_time()}
        if done:
            info["metrics"] = self._core.engine.metrics()
        return np.concatenate(obs), float(sum(rewards)), False, bool(done), info

    def close(self):
        pass
