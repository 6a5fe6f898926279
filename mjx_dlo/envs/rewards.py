"""Goal metrics between the bar's feature points F (4, 3) and the goal's F_d (4, 3), m; reward = -metric.

- ``max`` (the paper's choice): max_i ||F_i - F_d,i||.
- ``mean``: mean_i ||F_i - F_d,i||.
- ``sum``: sum_i ||F_i - F_d,i|| (what the authors' code calls "DTW").
- ``dtw``: a real dynamic-time-warping distance between the two point sequences (Euclidean local cost,
  steps (1,0), (0,1), (1,1)), the sum of the local costs along the best monotone alignment.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

NAMES = ("max", "mean", "sum", "dtw")


def check(name: str) -> None:
    if name not in NAMES:
        raise ValueError(f"unknown reward {name!r}; choose from {NAMES}")


def distances(f: jax.Array, goal: jax.Array) -> jax.Array:
    """(m,) distances between matching feature points, m."""
    return jnp.linalg.norm(f - goal, axis=-1)


def dtw(a: jax.Array, b: jax.Array) -> jax.Array:
    """Dynamic-time-warping distance between point sequences a (m, 3) and b (n, 3), m."""
    cost = jnp.linalg.norm(a[:, None, :] - b[None, :, :], axis=-1)  # (m, n)
    m, n = cost.shape
    inf = jnp.asarray(jnp.inf, cost.dtype)
    prev = jnp.concatenate([jnp.zeros(1, cost.dtype), jnp.full(n, inf)])  # row "-1": D[-1, -1] = 0
    for i in range(m):
        row = [inf]
        for j in range(n):
            row.append(cost[i, j] + jnp.minimum(jnp.minimum(prev[j + 1], row[j]), prev[j]))
        prev = jnp.stack(row)
        prev = prev.at[0].set(inf)
    return prev[-1]


def metric(name: str, f: jax.Array, goal: jax.Array) -> jax.Array:
    """The named metric () between feature points f (m, 3) and goal (m, 3), m."""
    check(name)
    if name == "dtw":
        return dtw(f, goal)
    d = distances(f, goal)
    return {"max": jnp.max, "mean": jnp.mean, "sum": jnp.sum}[name](d)
