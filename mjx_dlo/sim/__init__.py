"""The simulator: load a scene, move the gripper, read the bar's feature points.

    model = sim.load()                         # or sim.load(length=1.2, young=0.59e6, ...)
    state = sim.init(model)                    # bar at rest, arm at home (TCP pointing down)
    state = sim.move_tcp(model, state, pos, quat)   # the paper's control step; jit / vmap-able
    points = sim.features(model, state)        # (4, 3) m
    ref = sim.MujocoBackend(model)             # the same calls on MuJoCo's C engine (numpy)
    jax.jacfwd(lambda p: sim.features(model, sim.move_tcp(model, state, p, quat)))(pos)   # (4, 3, 3), exact

The modules, in the order the data flows through them:

- :mod:`~mjx_dlo.sim.types`: :class:`SimState`, the state both engines share; :mod:`~mjx_dlo.sim.options`: the
  control step's static :class:`Options` (``model.opt``).
- :mod:`~mjx_dlo.sim.scene`: the MJCF, compiled by MuJoCo, read into a :class:`SceneModel` (``load``, variants).
- :mod:`~mjx_dlo.sim.flex`: MuJoCo's flex forces, Hessian, block solve and ``discrete`` step in JAX.
- :mod:`~mjx_dlo.sim.statics`: Newton's method toward static equilibrium (factor, move, line search, solve).
- :mod:`~mjx_dlo.sim.robot`: the Panda's kinematic chain and IK.  :mod:`~mjx_dlo.sim.transforms`: rotations.
- :mod:`~mjx_dlo.sim.implicit`: derivatives of the settled bar by the implicit function theorem
  (:func:`with_material`, :func:`smallest_eigenvalue`, :func:`feature_jacobian`).
- :mod:`~mjx_dlo.sim.control`: the paper's control step (:func:`move_tcp`), differentiable.
- :mod:`~mjx_dlo.sim.batch`: many control steps, packed and over a device mesh (:func:`move_tcp_batch`).
- :mod:`~mjx_dlo.sim.mujoco`: :class:`MujocoBackend`, MuJoCo's C engine on the same MJCF.
- :mod:`~mjx_dlo.sim.beam`: beam theory for the bar (Euler buckling, lateral stiffness), the physics reference.
"""

from mjx_dlo.sim.batch import MAX_MESH_BATCH, MAX_MESH_CHUNK, chunk_sizes, mesh_chunk, move_tcp_batch
from mjx_dlo.sim.control import features, init, move_tcp, settle, step
from mjx_dlo.sim.implicit import feature_jacobian, smallest_eigenvalue, with_material
from mjx_dlo.sim.mujoco import MujocoBackend
from mjx_dlo.sim.options import CONVERGED_PATH, MAX_SUBROT, MAX_SUBSTEP, Options
from mjx_dlo.sim.scene import SceneModel, SceneParams, load
from mjx_dlo.sim.types import REASONS, SimState, check_command, joint_path_substeps

__all__ = [
    "REASONS",
    "CONVERGED_PATH",
    "MAX_SUBSTEP",
    "MAX_SUBROT",
    "MAX_MESH_BATCH",
    "MAX_MESH_CHUNK",
    "Options",
    "SceneModel",
    "SceneParams",
    "SimState",
    "load",
    "init",
    "features",
    "settle",
    "move_tcp",
    "move_tcp_batch",
    "step",
    "chunk_sizes",
    "mesh_chunk",
    "check_command",
    "joint_path_substeps",
    "MujocoBackend",
    "with_material",
    "smallest_eigenvalue",
    "feature_jacobian",
]
