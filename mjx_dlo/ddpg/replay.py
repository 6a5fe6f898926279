"""A functional replay buffer in JAX arrays: ``init / insert / sample``, sampling from explicit keys.

    buf = replay.init(50_000, num_envs, example)      # example: dict of per-transition arrays (shapes, dtypes)
    buf = replay.insert(buf, transitions)             # dict of (num_envs, ...): one vector step
    batch = replay.sample(buf, key, 128)              # dict of (workers=1, 128, ...)

Storage is a ring of vector steps: every leaf has shape (rows, num_envs, ...), rows = capacity // num_envs,
so one insert writes one row (no scatter) and the environment axis can be sharded across devices.
Sampling is uniform with replacement over the filled rows and all environments. With ``workers`` W > 1 the
environments form W equal groups and worker w draws its ``batch_size`` transitions from its group only: the
authors' scheme of W processes, each with its own environment and its own buffer.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class ReplayState:
    """Attributes:
      data: dict name -> (rows, num_envs, ...) stored transitions (row ``i`` = the i-th vector step mod rows).
      insert: () int32 next row to write.  rows: () int32 rows filled so far (at most ``capacity_rows``).
    """

    data: dict
    insert: jax.Array
    rows: jax.Array

    @property
    def capacity_rows(self) -> int:
        return int(jax.tree.leaves(self.data)[0].shape[0])

    @property
    def num_envs(self) -> int:
        return int(jax.tree.leaves(self.data)[0].shape[1])

    def size(self) -> jax.Array:
        """Transitions stored, () int32."""
        return self.rows * self.num_envs


def init(capacity: int, num_envs: int, example: dict) -> ReplayState:
    """An empty buffer of ``capacity`` transitions (rounded down to whole vector steps, at least one).

    ``example``: dict name -> array of one transition (shape and dtype; values ignored)."""
    if capacity < 1 or num_envs < 1:
        raise ValueError(f"replay capacity and num_envs must be positive, got {capacity}, {num_envs}")
    rows = max(1, int(capacity) // int(num_envs))
    data = jax.tree.map(lambda a: jnp.zeros((rows, num_envs, *jnp.shape(a)), jnp.asarray(a).dtype), example)
    return ReplayState(data=data, insert=jnp.int32(0), rows=jnp.int32(0))


def insert(state: ReplayState, transitions: dict) -> ReplayState:
    """Write one vector step: ``transitions`` dict name -> (num_envs, ...), overwriting the oldest row."""
    data = jax.tree.map(lambda d, x: jax.lax.dynamic_update_index_in_dim(d, x.astype(d.dtype), state.insert, 0),
                        state.data, transitions)
    cap = state.capacity_rows
    return ReplayState(data=data, insert=(state.insert + 1) % cap, rows=jnp.minimum(state.rows + 1, cap))


def sample(state: ReplayState, key: jax.Array, batch_size: int, workers: int = 1) -> dict:
    """Uniform sample with replacement: dict name -> (workers, batch_size, ...).

    Worker w draws from environments [w E / W, (w + 1) E / W) only (E = num_envs, W = workers)."""
    n_env = state.num_envs
    if n_env % workers:
        raise ValueError(f"num_envs ({n_env}) must be a multiple of workers ({workers})")
    per = n_env // workers
    k_row, k_env = jax.random.split(key)
    rows = jax.random.randint(k_row, (workers, batch_size), 0, jnp.maximum(state.rows, 1), jnp.int32)
    envs = jax.random.randint(k_env, (workers, batch_size), 0, per, jnp.int32)
    envs = envs + per * jnp.arange(workers, dtype=jnp.int32)[:, None]
    return jax.tree.map(lambda d: d[rows, envs], state.data)
