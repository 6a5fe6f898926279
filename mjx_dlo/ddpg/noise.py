"""Ornstein-Uhlenbeck exploration noise, one process per environment and action component, from keys.

The discretised process of the authors' code (rlkit's ``OUStrategy``, time step ``dt`` = 1):

    x_{t+1} = x_t + theta (mu - x_t) dt + sigma sqrt(dt) eps_t,   eps_t ~ N(0, 1),   x_0 = mu

an AR(1) process with lag-one correlation 1 - theta dt and stationary variance
sigma^2 dt / (1 - (1 - theta dt)^2) = sigma^2 / (2 theta - theta^2 dt), which tends to the continuous process's
sigma^2 / (2 theta) as dt -> 0 (theta 0.15, sigma 0.3, dt 1: std 0.569 instead of 0.548). Each environment's
process restarts at mu when its episode ends.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp


@dataclasses.dataclass(frozen=True)
class OUParams:
    """theta: mean reversion per unit time.  sigma: diffusion.  mu: mean.  dt: time per step (1 = the authors')."""

    theta: float = 0.15
    sigma: float = 0.3
    mu: float = 0.0
    dt: float = 1.0


def init(shape: tuple[int, ...], params: OUParams = OUParams()) -> jax.Array:
    """The processes at their start value mu: float32 array of ``shape`` (e.g. (num_envs, action_size))."""
    return jnp.full(shape, params.mu, jnp.float32)


def step(key: jax.Array, x: jax.Array, params: OUParams = OUParams()) -> jax.Array:
    """One step of every process in ``x`` (float32, any shape)."""
    eps = jax.random.normal(key, x.shape, jnp.float32)
    return x + params.theta * (params.mu - x) * params.dt + params.sigma * params.dt**0.5 * eps


def reset(x: jax.Array, mask: jax.Array, params: OUParams = OUParams()) -> jax.Array:
    """Restart the processes of the environments where ``mask`` (x.shape[0],) is true."""
    mask = jnp.reshape(mask, mask.shape + (1,) * (x.ndim - mask.ndim))
    return jnp.where(mask, jnp.asarray(params.mu, x.dtype), x)


def stationary_variance(params: OUParams = OUParams()) -> float:
    """Closed-form stationary variance of the discretised process: sigma^2 dt / (1 - (1 - theta dt)^2)."""
    a = 1.0 - params.theta * params.dt
    return params.sigma**2 * params.dt / (1.0 - a * a)
