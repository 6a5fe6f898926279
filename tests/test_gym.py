"""The Gymnasium interfaces (mjx_dlo.gym): Gymnasium's own environment checker, and the vector env."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import mjx_dlo
from mjx_dlo import goals
from mjx_dlo.gym import DloEnv, DloVectorEnv


@pytest.fixture(scope="module")
def small_env(model, tmp_path_factory):
    g = goals.load_or_generate(model, "seen_flat", n_per_zeta=1, folder=tmp_path_factory.mktemp("g"),
                               progress=False)
    return mjx_dlo.make("ac3", goals=g, model=model, episode_length=4)


def test_gymnasium_env_checker(small_env):
    env = DloEnv(env=small_env)
    check_env(env, skip_render_check=True)
    obs, info = env.reset(seed=3)
    assert obs.shape == (30,) and obs.dtype == np.float32 and "max_error" in info
    for _ in range(4):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert truncated  # episode_length = 4
    with pytest.raises(ValueError, match="NaN"):
        env.step(np.array([np.nan, 0, 0], np.float32))


def test_vector_env(small_env):
    venv = DloVectorEnv(env=small_env, num_envs=8)
    obs, _ = venv.reset(seed=0)
    venv.action_space.seed(0)  # seeded: unseeded random actions could reach a goal early
    assert obs.shape == (8, 30)
    ended_early = np.zeros(8, bool)  # reached the goal before the episode length (then reset at once)
    for k in range(4):
        obs, reward, terminated, truncated, info = venv.step(venv.action_space.sample())
        assert reward.shape == (8,) and np.all(np.isfinite(obs))
        ended_early |= terminated & (k < 3)
    assert not np.all(ended_early)
    full = ~ended_early
    assert np.all(truncated[full])  # those that ran the whole episode reached its length together ...
    assert np.all(np.asarray(venv._state.steps)[full] == 0)  # ... and were reset in the same step
    with pytest.raises(ValueError, match="shape"):
        venv.step(np.zeros((3, 3)))
