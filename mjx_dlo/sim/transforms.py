"""Small rotation helpers in pure JAX. Quaternions are (w, x, y, z), rotation matrices (3, 3).

All functions act on single values; use ``jax.vmap`` for batches.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def quat_mul(a: jax.Array, b: jax.Array) -> jax.Array:
    """Hamilton product a * b of two (4,) quaternions (rotation b first, then a)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return jnp.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def quat_conj(q: jax.Array) -> jax.Array:
    """Conjugate (= inverse for unit quaternions) of a (4,) quaternion."""
    return q * jnp.array([1.0, -1.0, -1.0, -1.0])


def quat_to_mat(q: jax.Array) -> jax.Array:
    """(4,) quaternion (normalised here) -> (3, 3) rotation matrix."""
    w, x, y, z = q / jnp.linalg.norm(q)
    return jnp.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def mat_to_quat(r: jax.Array) -> jax.Array:
    """(3, 3) rotation matrix -> unit (4,) quaternion with w >= 0 (Shepperd's method, branch-free)."""
    tr = r[0, 0] + r[1, 1] + r[2, 2]
    # Row k is 4 q_k q scaled: pick the one with the largest diagonal term for stability.
    cands = jnp.array(
        [
            [1 + tr, r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]],
            [r[2, 1] - r[1, 2], 1 + r[0, 0] - r[1, 1] - r[2, 2], r[0, 1] + r[1, 0], r[0, 2] + r[2, 0]],
            [r[0, 2] - r[2, 0], r[0, 1] + r[1, 0], 1 - r[0, 0] + r[1, 1] - r[2, 2], r[1, 2] + r[2, 1]],
            [r[1, 0] - r[0, 1], r[0, 2] + r[2, 0], r[1, 2] + r[2, 1], 1 - r[0, 0] - r[1, 1] + r[2, 2]],
        ]
    )
    q = cands[jnp.argmax(jnp.array([tr, r[0, 0], r[1, 1], r[2, 2]]))]
    q = q / jnp.linalg.norm(q)
    return jnp.where(q[0] < 0, -q, q)


def axis_angle_to_mat(axis: jax.Array, angle: jax.Array) -> jax.Array:
    """Rotation by ``angle`` (rad) about the unit (3,) ``axis`` (Rodrigues) -> (3, 3)."""
    x, y, z = axis
    k = jnp.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return jnp.eye(3) + jnp.sin(angle) * k + (1 - jnp.cos(angle)) * (k @ k)


def quat_to_axis_angle(q: jax.Array) -> jax.Array:
    """Log map: (4,) unit quaternion -> rotation vector axis * angle (3,), angle in [0, pi] rad."""
    q = jnp.where(q[0] < 0, -q, q)
    v = q[1:]
    s = jnp.linalg.norm(v)
    small = s < 1e-12
    scale = jnp.where(small, 2.0 / q[0], 2.0 * jnp.arctan2(s, q[0]) / jnp.where(small, 1.0, s))
    return v * scale


def mat_to_axis_angle(r: jax.Array) -> jax.Array:
    """Log map of a (3, 3) rotation matrix -> rotation vector (3,) in rad."""
    return quat_to_axis_angle(mat_to_quat(r))


def rotation_error(r_target: jax.Array, r: jax.Array) -> jax.Array:
    """World-frame rotation vector (3,) rad that takes ``r`` to ``r_target``: log(r_target r^T)."""
    return mat_to_axis_angle(r_target @ r.T)


def rot_x(a: jax.Array | float) -> jax.Array:
    """(3, 3) rotation about x by ``a`` rad."""
    c, s = jnp.cos(a), jnp.sin(a)
    return jnp.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: jax.Array | float) -> jax.Array:
    """(3, 3) rotation about y by ``a`` rad."""
    c, s = jnp.cos(a), jnp.sin(a)
    return jnp.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: jax.Array | float) -> jax.Array:
    """(3, 3) rotation about z by ``a`` rad."""
    c, s = jnp.cos(a), jnp.sin(a)
    return jnp.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
