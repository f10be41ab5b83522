"""Done-when 4: PettingZoo's `parallel_api_test` and Gymnasium's `check_env` pass, and
MaxPressure driven through the PettingZoo environment gives JiNan1's 276.15."""

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from pettingzoo.test import parallel_api_test

from fuzzylight.envs import GymEnv, ParallelEnv


def max_pressure(obs, signal):
    """MaxPressure from an intersection's observation (waiting counts of its entering and
    exiting lanes) and its layout: the index of the green with the largest pressure, the
    first on ties."""
    n_in, n_out = len(signal["entering"]), len(signal["exiting"])
    w_in = obs[:n_in]
    w_out = obs[2 * n_in:2 * n_in + n_out]
    pressure = [w_in[j] - sum(w_out[k] for k in signal["downstream"][j]) for j in range(n_in)]
    scores = [sum(pressure[j] for j in signal["phase_lanes"][g]) for g in signal["greens"]]
    return int(np.argmax(scores))


def test_parallel_api(jinan1):
    env = ParallelEnv(jinan1, episode_seconds=300)
    parallel_api_test(env, num_cycles=100)


def test_gymnasium_check_env(jinan1):
    env = GymEnv(jinan1, episode_seconds=300)
    check_env(env, skip_render_check=True)


def test_max_pressure_through_pettingzoo_gives_jinan1_reference(jinan1):
    env = ParallelEnv(jinan1)
    obs, infos = env.reset()
    assert len(env.agents) == 12
    steps = 0
    while env.agents:
        actions = {a: max_pressure(obs[a], env.signal(a)) for a in env.agents}
        obs, rewards, terms, truncs, infos = env.step(actions)
        steps += 1
    metrics = next(iter(infos.values()))["metrics"]
    assert steps == 240
    assert round(metrics["log_att"], 2) == 276.15, metrics
    assert round(metrics["engine_att"], 2) == 321.13, metrics


def test_gym_env_max_pressure_and_bad_actions(jinan1):
    env = GymEnv(jinan1, episode_seconds=600)
    obs, info = env.reset(seed=None)
    sizes = [2 * len(s["entering"]) + 2 * len(s["exiting"]) + len(s["greens"]) for s in env.signals]
    done = False
    while not done:
        parts = np.split(obs, np.cumsum(sizes)[:-1])
        action = [max_pressure(p, s) for p, s in zip(parts, env.signals)]
        obs, reward, term, trunc, info = env.step(action)
        assert reward <= 0
        done = term or trunc
    assert info["time"] == 600 and "metrics" in info
    with pytest.raises(ValueError, match="expected 0..3"):
        env.reset()
        env.step([7] * len(env.signals))
    with pytest.raises(ValueError, match="one green index per intersection"):
        env.step([0])
