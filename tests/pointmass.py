"""A point-mass reach task with a known solution, for training tests (same API as mjx_dlo.make's envs).

A point in [-1, 1]^2 moves by ``speed * action`` per step towards a random goal; reward = -distance; done
when within ``delta``. The optimal policy moves straight at the goal: action ~ (goal - pos) / |goal - pos|.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class PointMassState:
    pos: jax.Array
    goal: jax.Array
    obs: jax.Array
    reward: jax.Array
    done: jax.Array
    truncated: jax.Array
    metrics: dict
    steps: jax.Array


@dataclasses.dataclass(frozen=True)
class PointMass:
    episode_length: int = 20
    speed: float = 0.1
    delta: float = 0.05
    observation_size: int = 4
    action_size: int = 2
    mode: str = "point_mass"

    def _finish(self, pos, goal, steps) -> PointMassState:
        f = jnp.float32
        d = jnp.linalg.norm(pos - goal)
        done = d < self.delta
        return PointMassState(pos=pos, goal=goal, obs=jnp.concatenate([pos, goal]).astype(f), reward=(-d).astype(f),
                              done=done, truncated=steps >= self.episode_length,
                              metrics={"max_error": d.astype(f), "success": done.astype(f)},
                              steps=jnp.asarray(steps, jnp.int32))

    def reset(self, key: jax.Array) -> PointMassState:
        k1, k2 = jax.random.split(key)
        pos = jax.random.uniform(k1, (2,), jnp.float32, -1.0, 1.0)
        return self._finish(pos, jax.random.uniform(k2, (2,), jnp.float32, -1.0, 1.0), 0)

    def step(self, s: PointMassState, action: jax.Array) -> PointMassState:
        pos = jnp.clip(s.pos + self.speed * jnp.clip(action, -1.0, 1.0), -1.0, 1.0).astype(jnp.float32)
        return self._finish(pos, s.goal, s.steps + 1)


def success_rate(env: PointMass, act, key: jax.Array, n: int = 512):
    """Fraction of n random episodes in which the deterministic policy ``act(obs)`` reaches its goal."""

    def one(k):
        s = env.reset(k)

        def body(s, _):
            s = env.step(s, act(s.obs))
            return s, s.done

        _, done = jax.lax.scan(body, s, None, length=env.episode_length)
        return jnp.any(done)

    return float(jnp.mean(jax.jit(jax.vmap(one))(jax.random.split(key, n))))
