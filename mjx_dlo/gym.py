"""Gymnasium interfaces over the JAX environments, for users outside JAX (numpy in, numpy out).

    from mjx_dlo.gym import DloEnv, DloVectorEnv
    env = DloEnv("position", goals="seen")                 # a gymnasium.Env (passes its env checker)
    venv = DloVectorEnv("position", num_envs=256)          # a gymnasium.vector.VectorEnv, batched by jax.vmap

An episode terminates when the goal is reached (``terminated``; the paper's evaluation stops there) and is
truncated at the environment's episode length. The vector environment resets finished environments in the
same step (``AutoresetMode.SAME_STEP``) and returns their last observation in ``info["final_obs"]``.
"""

from __future__ import annotations

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium.vector import AutoresetMode

from mjx_dlo import env as env_lib


def _spaces(env: env_lib.Env) -> tuple[gym.spaces.Box, gym.spaces.Box]:
    # Positions (m), velocities (m per step) and angles (rad) of this task all lie well within +-10.
    obs = gym.spaces.Box(-10.0, 10.0, (env.observation_size,), np.float32)
    act = gym.spaces.Box(-1.0, 1.0, (env.action_size,), np.float32)
    return obs, act


def _metrics(s) -> dict:
    return {k: np.asarray(v) for k, v in s.metrics.items()}


class DloEnv(gym.Env):
    """One environment of :func:`mjx_dlo.make` as a ``gymnasium.Env``. Arguments as :func:`mjx_dlo.make`,
    or ``env=`` an already built :class:`mjx_dlo.env.Env`."""

    metadata = {"render_modes": []}

    def __init__(self, mode: str = "position", *, env: env_lib.Env | None = None, **kwargs):
        self.env = env if env is not None else env_lib.make(mode, **kwargs)
        self.observation_space, self.action_space = _spaces(self.env)
        self._reset = jax.jit(self.env.reset)
        self._step = jax.jit(self.env.step)
        self._state = None
        self._key = jax.random.PRNGKey(0)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self._key = jax.random.PRNGKey(seed)
        self._key, k = jax.random.split(self._key)
        if options and "goal_index" in options:
            self._state = self.env.reset_to(jnp.int32(options["goal_index"]))
        else:
            self._state = self._reset(k)
        return np.asarray(self._state.obs), _metrics(self._state)

    def step(self, action):
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        a = env_lib.check_action(self.env, action)
        self._state = self._step(self._state, jnp.asarray(a))
        s = self._state
        return (np.asarray(s.obs), float(s.reward), bool(s.done), bool(s.truncated), _metrics(s))


class DloVectorEnv(gym.vector.VectorEnv):
    """``num_envs`` environments stepped together by ``jax.vmap`` (one jitted call per step)."""

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(self, mode: str = "position", *, num_envs: int = 16, env: env_lib.Env | None = None, **kwargs):
        self.env = env if env is not None else env_lib.make(mode, **kwargs)
        self.num_envs = int(num_envs)
        self.single_observation_space, self.single_action_space = _spaces(self.env)
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, self.num_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, self.num_envs)
        e = self.env

        def step(state, action, key):
            new = jax.vmap(e.step)(state, action)
            fresh = jax.vmap(e.reset)(jax.random.split(key, self.num_envs))
            end = new.done | new.truncated
            nxt = jax.tree.map(lambda a, b: jnp.where(end.reshape(-1, *[1] * (a.ndim - 1)), a, b), fresh, new)
            return nxt, new

        self._step = jax.jit(step)
        self._reset = jax.jit(jax.vmap(e.reset))
        self._state = None
        self._key = jax.random.PRNGKey(0)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self._key = jax.random.PRNGKey(seed)
        self._key, k = jax.random.split(self._key)
        self._state = self._reset(jax.random.split(k, self.num_envs))
        return np.asarray(self._state.obs), _metrics(self._state)

    def step(self, actions):
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        a = env_lib.check_action(self.env, actions)
        if a.shape != (self.num_envs, self.env.action_size):
            raise ValueError(f"actions must have shape {(self.num_envs, self.env.action_size)}, got {a.shape}")
        self._key, k = jax.random.split(self._key)
        self._state, last = self._step(self._state, jnp.asarray(a), k)
        info = _metrics(last)
        info["final_obs"] = np.asarray(last.obs)
        return (np.asarray(self._state.obs), np.asarray(last.reward), np.asarray(last.done),
                np.asarray(last.truncated), info)
