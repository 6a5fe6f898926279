"""The same scene and control step on MuJoCo's C engine: the oracle of the tests, and a second backend.

``SceneModel.mj_model`` is the compiled scene with the bar's top layer re-assigned to the ``hand`` body (an
exact rigid grasp) and the bottom layer pinned. This module steps it with ``mujoco.mj_step``
(``integrator="discrete"``, Newton solver, or conjugate gradient where Newton's arrays outgrow the arena): the arm
follows the commanded joint path as a kinematic input (its joints get a huge armature, so the bar cannot push
it, and its state is written every step), then the bar settles dynamically until the fastest vertex moves slower
than ``settle_tol`` (1e-4 m/s, the authors' "settle until still").

Numpy in, numpy out, functional: a :class:`MjState` is a value; each call copies it into a private
``MjData``. Batches run on threads (``mj_step`` releases the GIL).
"""

from __future__ import annotations

import concurrent.futures as cf
import copy
import dataclasses
import os
import threading

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from mjx_dlo.sim import options, robot, scene, types
from mjx_dlo.sim.scene import SceneModel
from mjx_dlo.sim.transforms import mat_to_quat

#: Armature given to the arm's joints so that the bar's reaction cannot move the (kinematic) arm, kg m^2.
ARM_ARMATURE = 1e9
#: Longest TCP move (m) of one mj_step while the arm follows a commanded path (turns: ``sim.MAX_SUBROT``).
#: The JAX engine's path is finer (``sim.MAX_SUBSTEP``); fewer steps here make MuJoCo's control step no
#: slower, and every comparison of the two engines (tests, ``benchmarks/``) runs MuJoCo C with this one.
MAX_SUBSTEP = 0.015
#: MuJoCo's constraint solvers by name (``MujocoBackend(solver=...)``). Newton is the scene's. On the converged bar
#: (96,844 dofs) Newton's arrays outgrow the 1 GB arena (``scene.FINE_ARENA_BYTES``) once any constraint is active
#: (an arm joint at its limit: ``mjWARN_CNSTRFULL``); conjugate gradient's fit.
SOLVERS = {"newton": mujoco.mjtSolver.mjSOL_NEWTON, "cg": mujoco.mjtSolver.mjSOL_CG}


@dataclasses.dataclass(frozen=True)
class MjState:
    """A MuJoCo state of the scene. Arrays are float64 copies.

    Attributes:
      qpos: (nq,) and qvel: (nv,) of ``SceneModel.mj_model``.
      rejected: the last command was not applied; reason: index into ``sim.REASONS``.
      steps: mj_step calls the last command took (move + settle); settled: the speed criterion was met.
      warnings: MuJoCo warnings raised during the last command (should be 0).
    """

    qpos: np.ndarray
    qvel: np.ndarray
    rejected: bool = False
    reason: int = 0
    steps: int = 0
    settled: bool = True
    warnings: int = 0


def vertex_dofs(model: SceneModel) -> np.ndarray:
    """(nvert, 3) qpos/qvel address of each JAX-ordered vertex's slide joints (-1: vertex has none)."""
    m = model.mj_model
    out = -np.ones((len(model.vert_order), 3), dtype=int)
    for j, i in enumerate(model.vert_order):
        b = m.flex_vertbodyid[i]
        if b > 0 and m.body_jntnum[b] == 3:
            out[j] = m.jnt_qposadr[m.body_jntadr[b]] + np.arange(3)
    return out


def to_mujoco(model: SceneModel, x: np.ndarray, v: np.ndarray, q: np.ndarray,
              dofs: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(qpos, qvel) of ``mj_model`` for JAX-ordered vertex positions x, velocities v (nvert, 3), arm q (7,);
    ``dofs``: :func:`vertex_dofs` of the model, when the caller has it already."""
    m = model.mj_model
    dofs = vertex_dofs(model) if dofs is None else dofs
    free = dofs[:, 0] >= 0
    qpos, qvel = m.qpos0.copy(), np.zeros(m.nv)
    body_pos = m.body_pos[m.flex_vertbodyid[np.asarray(model.vert_order)]]
    qpos[dofs[free]] = np.asarray(x)[free] - body_pos[free]
    qvel[dofs[free]] = np.asarray(v)[free]  # slide joints: qpos address == dof address here
    qpos[list(model.arm.qpos_adr)] = q
    return qpos, qvel


def _vertex_velocities(dofs: np.ndarray, qvel: np.ndarray) -> np.ndarray:
    """JAX-ordered vertex velocities (nvert, 3) of ``qvel`` (0 for the pinned and held vertices), for the model's
    :func:`vertex_dofs` ``dofs``."""
    free = dofs[:, 0] >= 0
    v = np.zeros(dofs.shape)
    v[free] = np.asarray(qvel)[dofs[free]]
    return v


def vertex_positions(model: SceneModel, d: mujoco.MjData) -> np.ndarray:
    """JAX-ordered vertex positions (nvert, 3) of the MjData's current qpos (recomputes kinematics)."""
    mujoco.mj_kinematics(model.mj_model, d)
    mujoco.mj_flex(model.mj_model, d)
    return d.flexvert_xpos[list(model.vert_order)].copy()


class MujocoBackend:
    """MuJoCo's C engine doing the control step of :func:`mjx_dlo.sim.move_tcp`.

    Args:
      model: a loaded scene (``sim.load(...)``).
      timestep: the C engine's step, s. Small steps follow the bar's dynamics; large ones settle it in fewer
        steps. On the paper's bar, a control step takes about 58 mj_steps at 20 ms and 11 at 2 s, the largest
        timestep whose settled feature points stay within 1 mm of the JAX equilibrium in 90% of control
        steps; at larger ones the velocity stop (``settle_tol``) leaves the bar short of its equilibrium
        (``benchmarks/RESULTS.md``, "MuJoCo C's timestep").
      settle_tol: settle until the fastest vertex is slower than this, m/s.
      max_settle_steps: give up settling after this many steps (``MjState.settled`` is then False).
      max_substep, max_subrot, max_substeps: the gripper path is followed in as many steps as
        :func:`mjx_dlo.sim.joint_path_substeps` gives (one mj_step per sub-step).
      iterations, tolerance: MuJoCo's solver settings (high enough that it raises no warning).
      solver: MuJoCo's constraint solver, a key of :data:`SOLVERS`: ``"newton"`` (the scene's) or ``"cg"``
        (conjugate gradient: the one that steps the converged bar, ``mesh="converged"``).
      threads: worker threads for :meth:`move_tcp_batch` (default: all cores).
    """

    def __init__(
        self,
        model: SceneModel,
        *,
        timestep: float = 0.02,
        settle_tol: float = 1e-4,
        max_settle_steps: int = 5000,
        max_substep: float = MAX_SUBSTEP,
        max_subrot: float = options.MAX_SUBROT,
        max_substeps: int = 64,
        iterations: int = 2000,
        tolerance: float = 1e-12,
        threads: int | None = None,
        solver: str = "newton",
    ):
        if solver not in SOLVERS:
            raise ValueError(f"unknown MuJoCo solver {solver!r}: one of {sorted(SOLVERS)}")
        self.model = model
        m = copy.deepcopy(model.mj_model)
        m.opt.solver = SOLVERS[solver]
        m.opt.timestep = timestep
        m.opt.iterations = iterations
        m.opt.tolerance = tolerance
        arm_dofs = list(model.arm.dof_adr)
        m.dof_armature[arm_dofs] = ARM_ARMATURE
        m.dof_damping[arm_dofs] = 0.0
        self.m = m
        self.settle_tol = settle_tol
        self.max_settle_steps = max_settle_steps
        #: qpos addresses of the arm's joints, their dof addresses, and the free bar vertices' dof addresses.
        self.arm_qpos = list(model.arm.qpos_adr)
        self.arm_dofs = arm_dofs
        dofs = self._dofs = vertex_dofs(model)
        self.vertex_dofs = dofs[dofs[:, 0] >= 0].reshape(-1)
        self._local = threading.local()
        self._threads = threads or os.cpu_count() or 1
        self._ik = jax.jit(lambda q, p, r: robot.ik(model.arm, q, p, r))
        self._path = (max_substep, max_subrot, max_substeps)
        self._nsub = jax.jit(lambda q0, q1: types.joint_path_substeps(model, q0, q1, *self._path))

    # ------------------------------------------------------------------ state
    def _data(self) -> mujoco.MjData:
        d = getattr(self._local, "d", None)
        if d is None:
            d = self._local.d = mujoco.MjData(self.m)
        return d

    def init(self) -> MjState:
        """The bar at rest, the arm at home."""
        fm = self.model.flex
        qpos, qvel = to_mujoco(self.model, np.asarray(fm.x0), np.zeros(fm.x0.shape), np.asarray(self.model.home_q),
                               self._dofs)
        return MjState(qpos=qpos, qvel=qvel)

    def from_sim(self, state: types.SimState) -> MjState:
        """The MuJoCo state equal to a JAX :class:`mjx_dlo.sim.SimState`."""
        qpos, qvel = to_mujoco(self.model, np.asarray(state.x), np.asarray(state.v), np.asarray(state.q), self._dofs)
        return MjState(qpos=qpos, qvel=qvel)

    def positions(self, state: MjState) -> np.ndarray:
        """JAX-ordered bar vertex positions (nvert, 3), m."""
        d = self._data()
        d.qpos[:] = state.qpos
        return vertex_positions(self.model, d)

    def features(self, state: MjState) -> np.ndarray:
        """The 4 feature points (4, 3), m (the same definition as :func:`mjx_dlo.sim.features`)."""
        return np.asarray(scene.feature_points(self.model, jnp.asarray(self.positions(state))))

    def arm_q(self, state: MjState) -> np.ndarray:
        return state.qpos[self.arm_qpos].copy()

    # ------------------------------------------------------------------ control step
    def max_speed(self, qvel: np.ndarray) -> np.ndarray:
        """Speed of the fastest bar vertex, m/s, for qvel (..., nv) (``mj_model``'s velocities): shape (...)."""
        v = np.asarray(qvel)[..., self.vertex_dofs].astype(np.float64, copy=False)
        return np.linalg.norm(v.reshape(*v.shape[:-1], -1, 3), axis=-1).max(axis=-1)

    def joint_path(self, q0: np.ndarray, pos, quat) -> tuple[robot.IKResult, int]:
        """The arm's IK for a command from joint angles q0 (7,) and the number of joint-path sub-steps to it
        (:func:`mjx_dlo.sim.joint_path_substeps`; 0 when the IK rejects the command)."""
        res = self._ik(jnp.asarray(q0), jnp.asarray(pos), jnp.asarray(quat))
        if not bool(res.ok):
            return res, 0
        return res, int(self._nsub(jnp.asarray(q0), res.q))

    def settle(self, state: MjState, d: mujoco.MjData | None = None) -> MjState:
        """Step with the arm still until the fastest vertex is below ``settle_tol``."""
        d = d or self._data()
        d.qpos[:], d.qvel[:] = state.qpos, state.qvel
        warn0 = _warnings(d)
        steps = self._settle(d)
        return MjState(d.qpos.copy(), d.qvel.copy(), steps=steps, settled=self.max_speed(d.qvel) < self.settle_tol,
                       warnings=_warnings(d) - warn0)

    def _settle(self, d: mujoco.MjData) -> int:
        q = d.qpos[self.arm_qpos].copy()
        for k in range(self.max_settle_steps):
            if self.max_speed(d.qvel) < self.settle_tol:
                return k
            d.qvel[self.arm_dofs] = 0.0
            mujoco.mj_step(self.m, d)
            d.qpos[self.arm_qpos], d.qvel[self.arm_dofs] = q, 0.0
        return self.max_settle_steps

    def move_tcp(self, state: MjState, pos, quat) -> MjState:
        """Move the TCP to ``pos`` (3,) m, ``quat`` (4,) wxyz along the joint-space path and settle."""
        pos, quat = types.check_command(pos, quat)
        d = self._data()
        q0 = state.qpos[self.arm_qpos]
        res, n = self.joint_path(q0, pos, quat)
        if not bool(res.ok):
            return dataclasses.replace(state, rejected=True, reason=int(res.reason), steps=0)
        d.qpos[:], d.qvel[:] = state.qpos, state.qvel
        warn0 = _warnings(d)
        steps = self._follow(d, q0, np.asarray(res.q), n)
        settled = self.max_speed(d.qvel) < self.settle_tol
        finite = bool(np.all(np.isfinite(d.qpos)))
        if not finite:
            return dataclasses.replace(state, rejected=True, reason=len(robot.REASONS), steps=steps, settled=False)
        return MjState(d.qpos.copy(), d.qvel.copy(), steps=steps, settled=settled, warnings=_warnings(d) - warn0)

    def _follow(self, d: mujoco.MjData, q0: np.ndarray, q1: np.ndarray, n: int) -> int:
        """Step ``d`` with the arm following the straight joint path q0 -> q1 in ``n`` mj_steps, then settle it:
        the mj_step count."""
        h = self.m.opt.timestep
        q_prev = np.array(q0, np.float64)
        for k in range(1, n + 1):
            qk = q0 + k / n * (q1 - q0)
            d.qpos[self.arm_qpos], d.qvel[self.arm_dofs] = q_prev, (qk - q_prev) / h
            mujoco.mj_step(self.m, d)
            d.qpos[self.arm_qpos], d.qvel[self.arm_dofs] = qk, 0.0
            q_prev = qk
        return n + self._settle(d)

    # ------------------------------------------------------------------ the same step on SimState (jit-able)
    def step_states(self, states: types.SimState, pos: jax.Array, quat: jax.Array) -> types.SimState:
        """:func:`mjx_dlo.sim.move_tcp_batch` on MuJoCo's C engine: the control step of a batch of JAX
        :class:`~mjx_dlo.sim.SimState` (leading axis; ``pos`` (n, 3) m, ``quat`` (n, 4) wxyz), traceable, so an
        environment steps its bars on either engine inside one jitted rollout (``Env.on(backend)``).

        The IK and the path's sub-steps are JAX's (as in :meth:`move_tcp`); the arm's path and the settle run
        on this engine's threads through ``jax.pure_callback`` (the bar's positions and velocities go in and
        out as ``SimState.x`` / ``v``; MuJoCo's solver warm start is not carried). A command the arm cannot
        follow keeps the state (``rejected`` with the IK's reason); a bar that becomes non-finite keeps it too
        and is flagged ``diverged``. ``iterations`` counts mj_steps; ``residual`` is not measured (0)."""
        arm = self.model.arm
        res = jax.vmap(lambda q, p, r: robot.ik(arm, q, p, r))(states.q, pos, quat)
        n = jax.vmap(lambda q0, q1: types.joint_path_substeps(self.model, q0, q1, *self._path))(states.q, res.q)
        n = jnp.where(res.ok, n, 0).astype(jnp.int32)
        b = states.x.shape[0]
        shapes = (jax.ShapeDtypeStruct(states.x.shape, jnp.float64), jax.ShapeDtypeStruct(states.v.shape, jnp.float64),
                  jax.ShapeDtypeStruct((b,), jnp.int32), jax.ShapeDtypeStruct((b,), jnp.bool_))
        x, v, steps, finite = jax.pure_callback(self._follow_batch, shapes, states.x, states.v, states.q, res.q, n,
                                                vmap_method="sequential")
        applied = res.ok & finite
        keep = lambda new, old: jnp.where(applied.reshape((b,) + (1,) * (new.ndim - 1)), new, old)  # noqa: E731
        q = keep(res.q, states.q)
        tcp_pos, tcp_rot = jax.vmap(lambda qq: robot.tcp_pose(arm, qq))(q)
        return types.SimState(
            x=keep(x, states.x), v=keep(v, states.v), q=q, tcp_pos=tcp_pos,
            tcp_quat=jax.vmap(mat_to_quat)(tcp_rot), rejected=~applied,
            reason=jnp.where(res.ok, jnp.where(applied, 0, len(robot.REASONS)), res.reason).astype(jnp.int32),
            diverged=res.ok & ~finite, iterations=steps, residual=jnp.zeros(b, jnp.float64))

    def _follow_batch(self, x, v, q0, q1, n):
        """The callback of :meth:`step_states` (numpy): each environment's path and settle, on the threads."""
        x, v, q0, q1, n = (np.asarray(a) for a in (x, v, q0, q1, n))

        def one(i):
            if n[i] == 0:
                return x[i], v[i], 0, True
            d = self._data()
            d.qpos[:], d.qvel[:] = to_mujoco(self.model, x[i], v[i], q0[i], self._dofs)
            steps = self._follow(d, q0[i], q1[i], int(n[i]))
            if not np.all(np.isfinite(d.qpos)):
                return x[i], v[i], steps, False
            return vertex_positions(self.model, d), _vertex_velocities(self._dofs, d.qvel), steps, True

        with cf.ThreadPoolExecutor(self._threads) as pool:
            out = list(pool.map(one, range(len(n))))
        return (np.stack([o[0] for o in out]).astype(np.float64), np.stack([o[1] for o in out]).astype(np.float64),
                np.asarray([o[2] for o in out], np.int32), np.asarray([o[3] for o in out], np.bool_))

    def move_tcp_batch(self, states: list[MjState], pos, quat) -> list[MjState]:
        """:meth:`move_tcp` for many environments at once, on ``threads`` threads. pos (n, 3), quat (n, 4)."""
        pos, quat = types.check_command(pos, quat, (len(states),))
        with cf.ThreadPoolExecutor(self._threads) as pool:
            return list(pool.map(self.move_tcp, states, pos, quat))


def _warnings(d: mujoco.MjData) -> int:
    return int(sum(w.number for w in d.warning))
