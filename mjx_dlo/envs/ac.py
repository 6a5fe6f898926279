"""The single-agent baselines AC3 and AC6: :class:`ACEnv`."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from mjx_dlo.envs.base import THETA_LIMIT, Env, f32_concat
from mjx_dlo.envs.goals import ACTION_SCALE


@dataclasses.dataclass(frozen=True, eq=False)
class ACEnv(Env):
    """The single-agent baselines: AC3 moves the TCP; with ``rotate`` (AC6) the action also turns the gripper
    (``ACTION_SCALE`` rad per unit, each angle within +-``THETA_LIMIT``). Episodes start pointing down.

    The default pose box is the union of all orientations' boxes (which cuts no goal out: the paper compares them
    on the MultiAC6 goal sets), or the authors' zeta = 0 box (``flat``) when every goal has zeta = 0."""

    rotate: bool = False

    @property
    def mode(self) -> str:
        return "ac6" if self.rotate else "ac3"

    @property
    def action_size(self) -> int:
        return 6 if self.rotate else 3

    @property
    def observation_size(self) -> int:
        return 36 if self.rotate else 30

    @classmethod
    def default_box(cls, zetas: np.ndarray) -> str:
        return "union" if np.any(zetas != 0) else "flat"

    @classmethod
    def start_zetas_of(cls, zetas: np.ndarray) -> np.ndarray:
        return np.zeros_like(zetas)

    def start_theta(self, zeta: jax.Array) -> jax.Array:
        return jnp.zeros(3)

    def command(self, tcp_pos, theta, action, start_index):
        target, theta = super().command(tcp_pos, theta, action, start_index)
        if self.rotate:
            theta = jnp.clip(theta + ACTION_SCALE * action[3:], -THETA_LIMIT, THETA_LIMIT)
        return target, theta

    def observe(self, tcp_pos, prev_tcp, theta, prev_theta, zeta, features, goal):
        """AC3 (30,) as :class:`PositionEnv`; AC6 (36,): [tcp, theta, tcp velocity, theta velocity, features,
        goal]."""
        if not self.rotate:
            return super().observe(tcp_pos, prev_tcp, theta, prev_theta, zeta, features, goal)
        return f32_concat(tcp_pos, theta, tcp_pos - prev_tcp, theta - prev_theta, features.reshape(-1),
                           goal.reshape(-1))
