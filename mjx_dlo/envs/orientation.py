"""Agent_o, MultiAC6's orientation agent: :class:`OrientationEnv`."""

from __future__ import annotations

import dataclasses
from typing import ClassVar

import jax
import jax.numpy as jnp
import numpy as np

from mjx_dlo import sim
from mjx_dlo.envs.base import ORIENTATION_DELTA, THETA_LIMIT, Env, EnvState, f32_concat
from mjx_dlo.envs.goals import ACTION_SCALE
from mjx_dlo.sim.scene import SceneModel


@dataclasses.dataclass(frozen=True, eq=False)
class OrientationEnv(Env):
    """Agent_o (MultiAC6's orientation agent): no bar physics; the action turns the gripper's angles by
    ``ACTION_SCALE`` rad per unit (within +-``THETA_LIMIT``), or, ``one_shot`` (the authors' code), is the
    angles themselves, in [-1, 1] rad. Success: the RMSE to the goal's zeta under 3 degrees."""

    MODE: ClassVar[str] = "orientation"
    OBSERVATION_SIZE: ClassVar[int] = 18
    PHYSICAL: ClassVar[bool] = False
    DELTA: ClassVar[float] = ORIENTATION_DELTA
    EPISODE_LENGTH: ClassVar[int] = 100

    one_shot: bool = False

    @classmethod
    def start_states_of(cls, model: SceneModel, zetas: np.ndarray) -> sim.SimState:
        return jax.vmap(lambda _: sim.init(model))(jnp.arange(len(zetas)))

    def start_theta(self, zeta: jax.Array) -> jax.Array:
        return jnp.zeros(3)

    def _step(self, state: EnvState, action: jax.Array) -> EnvState:
        action, info = self._begin(state, action)
        info["theta"] = action if self.one_shot else jnp.clip(info["theta"] + ACTION_SCALE * action,
                                                              -THETA_LIMIT, THETA_LIMIT)
        no = jnp.zeros((), bool)
        return self._finish(state.sim, info, state.steps + 1, rejected=no, diverged=no)

    def step_batch(self, states: EnvState, actions: jax.Array, chunk: int = 64, mesh=None) -> EnvState:
        """``jax.vmap(env.step)``: no bar to settle."""
        return jax.vmap(self.step)(states, actions)

    def observe(self, tcp_pos, prev_tcp, theta, prev_theta, zeta, features, goal):
        """(18,): [theta, zeta, goal]."""
        return f32_concat(theta, zeta, goal.reshape(-1))

    def errors(self, theta, zeta, features, goal):
        """All three are the RMSE between theta (3,) and zeta (3,), rad."""
        err = jnp.sqrt(jnp.mean((theta - zeta) ** 2))
        return err, err, err
