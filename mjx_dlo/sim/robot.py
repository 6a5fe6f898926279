"""Franka Panda kinematics read from a compiled ``mujoco.MjModel`` and evaluated in pure JAX.

The arm (``assets/panda.xml``) is looked up by name (bodies ``link0..link7``, ``hand``, joints
``joint1..joint7``, site ``tcp``), so any model containing it works, e.g. the full scene.
Units: metres, radians; quaternions (w, x, y, z); everything per single arm configuration, use
``jax.vmap`` for batches.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct

from mjx_dlo.sim.transforms import (
    mat_to_quat,
    quat_mul,
    quat_to_mat,
    rot_x,
    rot_y,
    rotation_error,
)

N_JOINTS = 7
HOME_Q = (0.0, 0.0, 0.0, -math.pi / 2, 0.0, math.pi / 2, math.pi / 4)
REASONS = ("ok", "position error", "orientation error", "joint limit", "non-finite")

# Workspace of the task: TCP box (m) and tilt (rad) about x, y of the pointing-down orientation.
WORKSPACE_LOW = (0.334, -0.50, 0.211)
WORKSPACE_HIGH = (0.684, 0.50, 0.521)
WORKSPACE_TILT = 0.5


@struct.dataclass
class Arm:
    """Kinematic constants of the Panda chain link1..link7, hand (copied out of an MjModel).

    The constant rotations (MuJoCo's body and site quaternions) are stored as matrices, computed once here,
    so that a traced :func:`tcp_pose` converts no quaternion. Converted inside the chain, they make up about
    half of the 15,147 operations of a traced control step (``jit(vmap(move_tcp))``: 8,366 without them;
    ``benchmarks/RESULTS.md``, "Compilation and the test suite").
    """

    base_pos: jax.Array  # (3,) world position of link0 at qpos0
    base_rot: jax.Array  # (3, 3) world orientation of link0 at qpos0
    body_pos: jax.Array  # (8, 3) link1..link7, hand: position in the parent body frame
    body_rot: jax.Array  # (8, 3, 3) orientation in the parent body frame
    jnt_pos: jax.Array  # (7, 3) hinge anchor in its body frame
    jnt_axis: jax.Array  # (7, 3) unit hinge axis in its body frame
    jnt_cross: jax.Array  # (7, 3, 3) [axis]_x, the cross-product matrix of jnt_axis (Rodrigues' K)
    jnt_ref: jax.Array  # (7,) qpos0 of the joints (MuJoCo rotates by q - qpos0)
    jnt_range: jax.Array  # (7, 2) joint limits [lo, hi], rad
    site_pos: jax.Array  # (3,) tcp site position in the hand frame
    site_rot: jax.Array  # (3, 3) tcp site orientation in the hand frame
    qpos_adr: tuple[int, ...] = struct.field(pytree_node=False)  # qpos addresses of joint1..7
    dof_adr: tuple[int, ...] = struct.field(pytree_node=False)  # dof (qvel) addresses of joint1..7


def _id(m: mujoco.MjModel, obj: mujoco.mjtObj, name: str) -> int:
    i = mujoco.mj_name2id(m, obj, name)
    if i < 0:
        raise ValueError(f"model has no {obj.name[6:].lower()} named {name!r}: is the panda in it?")
    return i


def arm_from_model(m: mujoco.MjModel, prefix: str = "") -> Arm:
    """Read the Panda chain out of a compiled model that contains ``assets/panda.xml``.

    ``prefix`` is prepended to every name (e.g. the prefix given to ``MjSpec.attach``).
    """
    name = lambda obj, n: _id(m, obj, prefix + n)  # noqa: E731
    names = [f"link{i}" for i in range(1, 8)] + ["hand"]
    bodies = [name(mujoco.mjtObj.mjOBJ_BODY, n) for n in names]
    joints = [name(mujoco.mjtObj.mjOBJ_JOINT, f"joint{i}") for i in range(1, 8)]
    site = name(mujoco.mjtObj.mjOBJ_SITE, "tcp")
    link0 = name(mujoco.mjtObj.mjOBJ_BODY, "link0")
    for parent, child, n in zip([link0, *bodies[:-1]], bodies, names, strict=True):
        if m.body_parentid[child] != parent:
            raise ValueError(f"body {n!r} is not a child of the previous link")
    for j, b, n in zip(joints, bodies[:-1], names[:-1], strict=True):
        if m.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE or m.jnt_bodyid[j] != b or m.body_jntnum[b] != 1:
            raise ValueError(f"{n!r} must carry exactly one hinge joint")
    if m.body_jntnum[bodies[-1]] != 0 or m.site_bodyid[site] != bodies[-1]:
        raise ValueError("hand must have no joint and carry the 'tcp' site")

    d = mujoco.MjData(m)  # qpos = qpos0
    mujoco.mj_kinematics(m, d)
    lo_hi = np.where(m.jnt_limited[joints, None], m.jnt_range[joints], [-np.inf, np.inf])
    f = jnp.asarray
    axis = m.jnt_axis[joints]
    return Arm(
        base_pos=f(d.xpos[link0]),
        base_rot=quat_to_mat(f(d.xquat[link0])),
        body_pos=f(m.body_pos[bodies]),
        body_rot=jax.vmap(quat_to_mat)(f(m.body_quat[bodies])),
        jnt_pos=f(m.jnt_pos[joints]),
        jnt_axis=f(axis),
        jnt_cross=f(np.cross(axis[:, None, :], -np.eye(3))),
        jnt_ref=f(m.qpos0[m.jnt_qposadr[joints]]),
        jnt_range=f(lo_hi),
        site_pos=f(m.site_pos[site]),
        site_rot=quat_to_mat(f(m.site_quat[site])),
        qpos_adr=tuple(int(a) for a in m.jnt_qposadr[joints]),
        dof_adr=tuple(int(a) for a in m.jnt_dofadr[joints]),
    )


def _chain(arm: Arm, q: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """Forward pass as in ``mj_kinematics``.

    Returns TCP position (3,), TCP rotation (3, 3), joint anchors (7, 3) and world joint axes (7, 3).
    """
    p, r = arm.base_pos, arm.base_rot
    anchors, axes = [], []
    for i in range(N_JOINTS + 1):
        p = p + r @ arm.body_pos[i]
        r = r @ arm.body_rot[i]
        if i < N_JOINTS:  # hinge at jnt_pos about jnt_axis, both in the body frame
            anchor = p + r @ arm.jnt_pos[i]
            anchors.append(anchor)
            axes.append(r @ arm.jnt_axis[i])
            # Rodrigues: I + sin(a) K + (1 - cos(a)) K^2, K = [axis]_x (transforms.axis_angle_to_mat)
            a, k = q[i] - arm.jnt_ref[i], arm.jnt_cross[i]
            r = r @ (jnp.eye(3) + jnp.sin(a) * k + (1 - jnp.cos(a)) * (k @ k))
            p = anchor - r @ arm.jnt_pos[i]
    return p + r @ arm.site_pos, r @ arm.site_rot, jnp.stack(anchors), jnp.stack(axes)


def tcp_pose(arm: Arm, q: jax.Array) -> tuple[jax.Array, jax.Array]:
    """q (7,) rad -> TCP position (3,) m and rotation (3, 3) (columns: TCP axes in world)."""
    p, r, _, _ = _chain(arm, q)
    return p, r


def tcp_pose_quat(arm: Arm, q: jax.Array) -> tuple[jax.Array, jax.Array]:
    """q (7,) rad -> TCP position (3,) m and orientation quaternion (4,) wxyz, w >= 0."""
    p, r = tcp_pose(arm, q)
    return p, mat_to_quat(r)


def tcp_jacobian(arm: Arm, q: jax.Array) -> jax.Array:
    """Geometric Jacobian (6, 7) of the TCP: rows 0-2 linear velocity (m/rad), 3-5 angular (world)."""
    p, _, anchors, axes = _chain(arm, q)
    return jnp.concatenate([jnp.cross(axes, p - anchors).T, axes.T])


@struct.dataclass
class IKResult:
    """Result of :func:`ik`. ``reason`` indexes :data:`REASONS`."""

    q: jax.Array  # (7,) rad, always finite and within the joint limits
    pos_error: jax.Array  # () m, |pos - tcp(q)| (inf for non-finite input)
    rot_error: jax.Array  # () rad, angle of quat * tcp(q)^-1
    ok: jax.Array  # () bool: both errors within tolerance
    reason: jax.Array  # () int32: 0 ok, 1 position, 2 orientation, 3 joint limit, 4 non-finite


def ik(
    arm: Arm,
    q0: jax.Array,
    pos: jax.Array,
    quat: jax.Array,
    iters: int = 60,
    damping: float = 1e-3,
    rot_weight: float = 0.2,
    max_step: float = 0.4,
    pos_tol: float = 0.01,
    rot_tol: float = 0.02,
    step_tol: float = 1e-12,
) -> IKResult:
    """Damped-least-squares IK for a TCP pose, warm-started at q0; jit- and vmap-able.

    Args:
      q0: (7,) rad start configuration (clipped into the limits).
      pos: (3,) m target TCP position; quat: (4,) wxyz target TCP orientation (normalised here).
      iters: most Gauss-Newton/DLS iterations (a ``lax.while_loop``; under ``vmap`` the batch runs until its
        last member stops, the others held where they stopped).
      damping: DLS damping (m); rot_weight: metres per radian of orientation error in the residual.
      max_step: largest joint change per iteration (rad).
      pos_tol, rot_tol: acceptance tolerances (m, rad).
      step_tol: stop when no joint of either solve (limited, free) moved more than this in an iteration
        (rad): converged, or stuck on a limit.

    Each iteration takes a DLS step with the joints frozen that sit on a limit and whose descent
    direction (J^T e) points outwards, then clips onto the limits. A second solve without limits runs
    alongside: if it reaches the target and the limited one does not, the reason is "joint limit"
    (its solution is used when wrapping the joints by 2 pi brings it inside the limits).
    A rejected command returns the best limited configuration found; non-finite input returns q0
    (its non-finite entries set to 0, clipped into the limits).
    """
    lo, hi = arm.jnt_range[:, 0], arm.jnt_range[:, 1]
    qn = jnp.linalg.norm(quat)
    finite = jnp.all(jnp.isfinite(pos)) & jnp.all(jnp.isfinite(quat)) & jnp.isfinite(qn) & (qn > 1e-9)
    finite &= jnp.all(jnp.isfinite(q0))
    q_start = jnp.clip(jnp.where(jnp.isfinite(q0), q0, 0.0), lo, hi)
    pos_t = jnp.where(finite, pos, 0.0)
    r_t = quat_to_mat(jnp.where(finite, quat, jnp.array([1.0, 0.0, 0.0, 0.0])))
    w = jnp.array([1.0, 1.0, 1.0, rot_weight, rot_weight, rot_weight])

    def residual(q):
        p, r, anchors, axes = _chain(arm, q)
        jac = jnp.concatenate([jnp.cross(axes, p - anchors).T, axes.T])
        return w * jnp.concatenate([pos_t - p, rotation_error(r_t, r)]), w[:, None] * jac

    def dls(jac, err):
        return jac.T @ jnp.linalg.solve(jac @ jac.T + damping**2 * jnp.eye(6), err)

    def step(q, limited):
        err, jac = residual(q)
        # Active set: freeze the joints on a limit whose descent direction J^T e points outwards.
        g = jac.T @ err
        blocked = limited & (((q <= lo) & (g < 0)) | ((q >= hi) & (g > 0)))
        dq = jnp.where(blocked, 0.0, dls(jnp.where(blocked, 0.0, jac), err))
        dq = dq * jnp.minimum(1.0, max_step / (jnp.max(jnp.abs(dq)) + 1e-12))
        q = q + dq
        return jnp.where(limited, jnp.clip(q, lo, hi), q)

    limited = jnp.array([True, False])[:, None]

    def body(carry):
        i, qs, _ = carry
        new = jax.vmap(step)(qs, limited)
        return i + 1, new, jnp.max(jnp.abs(new - qs))

    def going(carry):
        i, _, change = carry
        return (i < iters) & (change > step_tol)

    init = (jnp.int32(0), jnp.stack([q_start] * 2), jnp.asarray(jnp.inf, q_start.dtype))
    _, qs, _ = jax.lax.while_loop(going, body, init)

    def errors(q):
        p, r = tcp_pose(arm, q)
        return jnp.linalg.norm(pos_t - p), jnp.linalg.norm(rotation_error(r_t, r))

    pe, re = jax.vmap(errors)(qs)
    reached = (pe <= pos_tol) & (re <= rot_tol)
    q_wrap = lo + jnp.mod(qs[1] - lo, 2 * jnp.pi)  # free solution, joints wrapped by 2 pi
    use_free = ~reached[0] & reached[1] & jnp.all(q_wrap <= hi)
    ok = finite & (reached[0] | use_free)
    reason = jnp.select(
        [ok, ~finite, reached[1], pe[0] > pos_tol], jnp.array([0, 4, 3, 1], jnp.int32), jnp.int32(2)
    )
    k = jnp.where(use_free, 1, 0)
    return IKResult(
        q=jnp.where(finite, jnp.where(use_free, q_wrap, qs[0]), q_start),
        pos_error=jnp.where(finite, pe[k], jnp.inf),
        rot_error=jnp.where(finite, re[k], jnp.inf),
        ok=ok,
        reason=reason,
    )


def check_pose_input(pos, quat) -> tuple[np.ndarray, np.ndarray]:
    """API-boundary check (not for use inside jit): pos (..., 3) m, quat (..., 4) wxyz.

    Returns both as float64 numpy arrays; raises ``ValueError`` on wrong shapes or batch mismatch.
    """
    pos, quat = np.asarray(pos, dtype=np.float64), np.asarray(quat, dtype=np.float64)
    if pos.ndim < 1 or pos.shape[-1] != 3:
        raise ValueError(f"position must have shape (..., 3), got {pos.shape}")
    if quat.ndim < 1 or quat.shape[-1] != 4:
        raise ValueError(f"quaternion (w, x, y, z) must have shape (..., 4), got {quat.shape}")
    if pos.shape[:-1] != quat.shape[:-1]:
        raise ValueError(f"batch shapes differ: position {pos.shape}, quaternion {quat.shape}")
    return pos, quat


@functools.partial(jax.jit, static_argnums=1)
def sample_workspace_poses(key: jax.Array, n: int) -> tuple[jax.Array, jax.Array]:
    """n TCP target poses of the task workspace: positions (n, 3) m uniform in the box, orientations
    (n, 4) wxyz = pointing down R_x(pi) times R_x(a) R_y(b), a, b uniform in +-WORKSPACE_TILT."""
    kp, ka = jax.random.split(key)
    pos = jax.random.uniform(kp, (n, 3), minval=jnp.array(WORKSPACE_LOW), maxval=jnp.array(WORKSPACE_HIGH))
    ab = jax.random.uniform(ka, (n, 2), minval=-WORKSPACE_TILT, maxval=WORKSPACE_TILT)
    quat = jax.vmap(lambda a, b: mat_to_quat(rot_x(jnp.pi) @ rot_x(a) @ rot_y(b)))(ab[:, 0], ab[:, 1])
    return pos, quat


__all__ = [
    "HOME_Q",
    "REASONS",
    "Arm",
    "IKResult",
    "arm_from_model",
    "check_pose_input",
    "ik",
    "quat_mul",
    "sample_workspace_poses",
    "tcp_jacobian",
    "tcp_pose",
    "tcp_pose_quat",
]
