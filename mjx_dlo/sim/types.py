"""What both engines share: the simulator's state, the reasons a command is rejected, the sub-steps of a
commanded path, and the checks of a command at the API boundary. :mod:`mjx_dlo.sim` (JAX) and
:mod:`mjx_dlo.sim.mujoco` (MuJoCo's C engine) both build on it; ``sim`` re-exports every name.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from mjx_dlo.sim import robot
from mjx_dlo.sim.scene import SceneModel
from mjx_dlo.sim.transforms import rotation_error

#: Reasons a command is rejected, indexed by ``SimState.reason`` (IK reasons, then the simulator's own).
REASONS = (*robot.REASONS, "no equilibrium")


@struct.dataclass
class SimState:
    """State of one simulated scene (float64). Batch it with ``jax.vmap``.

    Attributes:
      x: (nvert, 3) bar vertex positions, m (layer-major; see :mod:`mjx_dlo.sim.flex`).
      v: (nvert, 3) vertex velocities, m/s (zero after a quasi-static control step).
      q: (7,) arm joint angles, rad.
      tcp_pos: (3,) TCP position, m.  tcp_quat: (4,) TCP orientation, wxyz.
      rejected: () bool, the last command was not applied (``reason`` says why).
      reason: () int32 index into :data:`REASONS` (0 when the last command was applied).
      diverged: () bool, the bar's state became non-finite or left the scene (the state is kept as before).
      iterations: () int32 Newton iterations the last control step took (all sub-steps).
      residual: () N, largest net force on a free vertex after the last settle.
    """

    x: jax.Array
    v: jax.Array
    q: jax.Array
    tcp_pos: jax.Array
    tcp_quat: jax.Array
    rejected: jax.Array
    reason: jax.Array
    diverged: jax.Array
    iterations: jax.Array
    residual: jax.Array


def joint_path_substeps(
    model: SceneModel, q0: jax.Array, q1: jax.Array, max_substep: float, max_subrot: float, max_substeps: int
) -> jax.Array:
    """Number of sub-steps () int32 for the straight joint-space path q0 -> q1.

    Enough that consecutive TCP poses on the path (sampled at 8 points) are at most ``max_substep`` m and
    ``max_subrot`` rad apart; between 1 and ``max_substeps``.
    """
    s = jnp.linspace(0.0, 1.0, 9)
    poses = jax.vmap(lambda t: robot.tcp_pose(model.arm, q0 + t * (q1 - q0)))(s)
    dp = jnp.linalg.norm(jnp.diff(poses[0], axis=0), axis=-1)
    dr = jax.vmap(lambda a, b: jnp.linalg.norm(rotation_error(a, b)))(poses[1][1:], poses[1][:-1])
    n = jnp.ceil(jnp.maximum(jnp.sum(dp) / max_substep, jnp.sum(dr) / max_subrot))
    return jnp.clip(n, 1, max_substeps).astype(jnp.int32)


def check_command(pos, quat, batch_shape: tuple[int, ...] = ()) -> tuple[np.ndarray, np.ndarray]:
    """Validate a command at the API boundary (outside jit): shapes and finiteness.

    Raises ``ValueError`` naming the problem; returns float64 arrays.
    """
    pos, quat = robot.check_pose_input(pos, quat)
    if pos.shape[:-1] != tuple(batch_shape):
        raise ValueError(f"expected a command for batch shape {tuple(batch_shape)}, got position {pos.shape}")
    if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(quat))):
        raise ValueError("the commanded pose contains NaN or inf")
    if np.any(np.linalg.norm(quat, axis=-1) < 1e-9):
        raise ValueError("the commanded quaternion has zero norm")
    return pos, quat
