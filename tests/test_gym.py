"""The Gymnasium interfaces (mjx_dlo.envs.gym): Gymnasium's own environment checker, and the vector env."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import mjx_dlo
from mjx_dlo.envs import goals
from mjx_dlo.envs.gym import DloEnv, DloVectorEnv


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


def test_registered_ids_make_and_make_vec():
    """Importing mjx_dlo registers one id per mode: gymnasium.make builds a DloEnv, make_vec a DloVectorEnv."""
    import gymnasium as gym

    from mjx_dlo.envs import gym as dgym

    for name, mode in dgym.IDS.items():
        env = gym.make(name)
        assert isinstance(env.unwrapped, DloEnv) and env.unwrapped.env.mode == mode
        assert env.observation_space.shape == (env.unwrapped.env.observation_size,)
        venv = gym.make_vec(name, num_envs=3)
        assert isinstance(venv, DloVectorEnv) and venv.num_envs == 3 and venv.env.mode == mode
        assert venv.metadata["autoreset_mode"] == gym.vector.AutoresetMode.SAME_STEP
    with pytest.raises(ValueError, match="render_mode"):
        DloEnv("ac3", render_mode="ansi")


def test_vector_env_final_obs_as_gymnasium_specifies(small_env):
    """SAME_STEP autoreset: where an episode ended, the returned observation is the new episode's first, and
    info['final_obs'] / info['final_info'] hold the ended one's last, under the masks '_final_obs' /
    '_final_info'; elsewhere final_obs is None."""
    venv = DloVectorEnv(env=small_env, num_envs=4)
    venv.reset(seed=1)
    zero = np.zeros((4, 3), np.float32)  # no motion: no goal reached, every episode ends at its length together
    for _ in range(3):
        _, _, terminated, truncated, info = venv.step(zero)
        assert not (terminated | truncated).any() and "final_obs" not in info and info["_max_error"].all()
    ref = jax.vmap(small_env.step)(venv._state, jnp.asarray(zero))  # the ending step, taken directly
    obs, _, terminated, truncated, info = venv.step(zero)
    end = terminated | truncated
    assert end.all()
    np.testing.assert_array_equal(info["_final_obs"], end)
    np.testing.assert_array_equal(info["_final_info"], end)
    for i in range(4):
        np.testing.assert_allclose(info["final_obs"][i], np.asarray(ref.obs[i]), atol=1e-6)
    assert np.all(np.asarray(venv._state.steps) == 0)  # reset in the same step ...
    np.testing.assert_array_equal(obs, np.asarray(venv._state.obs))  # ... and the new episodes' obs returned
    assert info["final_info"]["_max_error"].all()
    np.testing.assert_allclose(info["final_info"]["max_error"], np.asarray(ref.metrics["max_error"]), atol=1e-6)


def test_record_video(small_env, tmp_path):
    """render_mode='rgb_array' renders the scene (mujoco.Renderer), so Gymnasium's RecordVideo records."""
    import gymnasium as gym

    env = gym.wrappers.RecordVideo(DloEnv(env=small_env, render_mode="rgb_array", width=96, height=64),
                                   str(tmp_path / "video"), episode_trigger=lambda k: True, disable_logger=True)
    env.reset(seed=0)
    frame = env.unwrapped.render()
    assert frame.shape == (64, 96, 3) and frame.dtype == np.uint8 and frame.std() > 0
    for _ in range(4):
        env.step(np.zeros(3, np.float32))
    env.close()
    videos = list((tmp_path / "video").glob("*.mp4"))
    assert videos and videos[0].stat().st_size > 0
