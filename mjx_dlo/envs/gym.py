"""Gymnasium interfaces over the JAX environments, for users outside JAX (numpy in, numpy out).

    import gymnasium as gym, mjx_dlo                       # importing mjx_dlo registers the ids (IDS)
    env = gym.make("mjx_dlo/Position-v0", goals="seen", render_mode="rgb_array")   # a DloEnv
    venv = gym.make_vec("mjx_dlo/Position-v0", num_envs=256)                        # a DloVectorEnv (jax.vmap)

An episode terminates when the goal is reached (``terminated``; the paper's evaluation stops there) and is
truncated at the environment's episode length. The vector environment resets finished environments in the
same step (``AutoresetMode.SAME_STEP``), as Gymnasium 1.x specifies for that mode: the returned observations
and top-level info are the new episodes' for those environments, and ``info["final_obs"]`` (an object array,
None where no episode ended) and ``info["final_info"]`` hold the ended episodes' last observation and info,
with the masks ``info["_final_obs"]`` and ``info["_final_info"]``.
"""

from __future__ import annotations

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium.vector import AutoresetMode

from mjx_dlo import envs as env_lib

#: Gymnasium ids: id -> the mode of :func:`mjx_dlo.make` (registered on ``import mjx_dlo``).
IDS = {"mjx_dlo/Position-v0": "position", "mjx_dlo/Orientation-v0": "orientation", "mjx_dlo/AC3-v0": "ac3",
       "mjx_dlo/AC6-v0": "ac6"}
RENDER_FPS = 10


def register() -> None:
    """Register :data:`IDS` with Gymnasium (``gym.make`` builds a :class:`DloEnv`, ``gym.make_vec`` a
    :class:`DloVectorEnv`); keyword arguments of ``make`` go to :func:`mjx_dlo.make`."""
    for name, mode in IDS.items():
        if name not in gym.registry:
            gym.register(name, entry_point="mjx_dlo.envs.gym:DloEnv",
                         vector_entry_point="mjx_dlo.envs.gym:DloVectorEnv", kwargs={"mode": mode})


def _spaces(env: env_lib.Env) -> tuple[gym.spaces.Box, gym.spaces.Box]:
    # Positions (m), velocities (m per step) and angles (rad) of this task all lie well within +-10.
    obs = gym.spaces.Box(-10.0, 10.0, (env.observation_size,), np.float32)
    act = gym.spaces.Box(-1.0, 1.0, (env.action_size,), np.float32)
    return obs, act


def _metrics(s) -> dict:
    return {k: np.asarray(v) for k, v in s.metrics.items()}


def _masked(info: dict, mask: np.ndarray) -> dict:
    """A vector environment's info in Gymnasium's layout: each key with its boolean mask ``_key``."""
    return {**info, **{f"_{k}": mask for k in info}}


class DloEnv(gym.Env):
    """One environment of :func:`mjx_dlo.make` as a ``gymnasium.Env``. Arguments as :func:`mjx_dlo.make`,
    or ``env=`` an already built :class:`mjx_dlo.envs.Env`."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": RENDER_FPS}

    def __init__(self, mode: str = "position", *, env: env_lib.Env | None = None, render_mode: str | None = None,
                 width: int = 320, height: int = 240, camera: str = "front", **kwargs):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"unknown render_mode {render_mode!r}; choose from {self.metadata['render_modes']}")
        self.env = env if env is not None else env_lib.make(mode, **kwargs)
        self.render_mode, self._view = render_mode, (width, height, camera)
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

    def render(self) -> np.ndarray | None:
        """The scene now, (height, width, 3) uint8 RGB, the goal's feature points in red (``render_mode="rgb_array"``;
        None otherwise). Rendered offscreen by :func:`mjx_dlo.viz.render_frames`."""
        if self.render_mode is None:
            return None
        if self._state is None:
            raise RuntimeError("call reset() before render()")
        from mjx_dlo import viz

        width, height, camera = self._view
        return viz.render_frames(self.env.model, self._state.sim, camera, width, height,
                                 goal_points=np.asarray(self._state.info["goal"]))[0]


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
        return np.asarray(self._state.obs), _masked(_metrics(self._state), np.ones(self.num_envs, bool))

    def step(self, actions):
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        a = env_lib.check_action(self.env, actions)
        if a.shape != (self.num_envs, self.env.action_size):
            raise ValueError(f"actions must have shape {(self.num_envs, self.env.action_size)}, got {a.shape}")
        self._key, k = jax.random.split(self._key)
        self._state, last = self._step(self._state, jnp.asarray(a), k)
        every = np.ones(self.num_envs, bool)
        info = _masked(_metrics(self._state), every)  # of the returned observations (new episodes' where reset)
        end = np.asarray(last.done) | np.asarray(last.truncated)
        if end.any():
            final_obs = np.full(self.num_envs, None, dtype=object)
            obs = np.asarray(last.obs)
            for i in np.flatnonzero(end):
                final_obs[i] = obs[i]
            final = {k: np.where(end.reshape(-1, *[1] * (v.ndim - 1)), v, np.zeros_like(v))
                     for k, v in _metrics(last).items()}
            info.update(final_obs=final_obs, _final_obs=end, final_info=_masked(final, end), _final_info=end)
        return (np.asarray(self._state.obs), np.asarray(last.reward), np.asarray(last.done),
                np.asarray(last.truncated), info)
