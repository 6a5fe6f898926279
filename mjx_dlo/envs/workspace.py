"""The paper's workspace boxes and gripper orientations (REFERENCE.md, from the authors' db.txt headers).

Boxes are absolute TCP positions (m), ``(low, high)`` corners. For each of the 8 gripper orientations zeta
(rotations about the TCP's x and y axes, rad) there is a pose box (where an episode may move the TCP: commands
are clipped to it) and goal boxes small (the "seen" training set), medium ("unseen") and large (= the pose
box, "large unseen"). The zeta = 0 sets of the AC3 / AC6 protocol have boxes of their own.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from mjx_dlo.sim.transforms import mat_to_quat, rot_x, rot_y, rot_z

#: The 8 orientations zeta = (x_rot, y_rot), rad, in the order of the authors' goal files.
ZETAS = np.array(
    [(0.5, 0.0), (-0.5, 0.0), (0.0, -0.5), (0.0, 0.5), (0.5, 0.5), (-0.5, 0.5), (0.5, -0.5), (-0.5, -0.5)]
)

_B = np.array  # (low, high)
_ZETA_BOXES = {
    # zeta: (pose box, small goal box, medium goal box)
    (0.5, 0.0): (_B([[0.404, -0.24, 0.211], [0.594, 0.50, 0.521]]),
                 _B([[0.454, -0.24, 0.271], [0.594, 0.25, 0.521]]),
                 _B([[0.404, -0.24, 0.271], [0.594, 0.35, 0.521]])),
    (-0.5, 0.0): (_B([[0.404, -0.48, 0.211], [0.594, 0.25, 0.521]]),
                  _B([[0.454, -0.25, 0.271], [0.594, 0.25, 0.521]]),
                  _B([[0.404, -0.35, 0.271], [0.594, 0.25, 0.521]])),
    (0.0, -0.5): (_B([[0.334, -0.30, 0.211], [0.494, 0.30, 0.521]]),
                  _B([[0.454, -0.20, 0.271], [0.494, 0.20, 0.521]]),
                  _B([[0.404, -0.25, 0.271], [0.494, 0.25, 0.521]])),
    (0.0, 0.5): (_B([[0.334, -0.40, 0.211], [0.684, 0.40, 0.521]]),
                 _B([[0.454, -0.25, 0.271], [0.604, 0.25, 0.521]]),
                 _B([[0.404, -0.30, 0.271], [0.654, 0.30, 0.521]])),
    (0.5, 0.5): (_B([[0.334, -0.40, 0.211], [0.604, 0.40, 0.521]]),
                 _B([[0.454, -0.25, 0.271], [0.604, 0.25, 0.521]]),
                 _B([[0.404, -0.30, 0.271], [0.604, 0.30, 0.521]])),
    (-0.5, 0.5): (_B([[0.334, -0.40, 0.211], [0.604, 0.40, 0.521]]),
                  _B([[0.454, -0.25, 0.271], [0.604, 0.25, 0.521]]),
                  _B([[0.404, -0.30, 0.271], [0.604, 0.30, 0.521]])),
    (0.5, -0.5): (_B([[0.334, -0.23, 0.211], [0.494, 0.51, 0.521]]),
                  _B([[0.454, -0.23, 0.271], [0.494, 0.25, 0.521]]),
                  _B([[0.404, -0.23, 0.271], [0.494, 0.35, 0.521]])),
    (-0.5, -0.5): (_B([[0.334, -0.50, 0.211], [0.494, 0.23, 0.521]]),
                   _B([[0.454, -0.25, 0.271], [0.494, 0.23, 0.521]]),
                   _B([[0.404, -0.35, 0.271], [0.494, 0.23, 0.521]])),
}
#: zeta = 0 (the AC3 / AC6 protocol, "without_orientation").
FLAT_POSE_BOX = _B([[0.404, -0.325, 0.221], [0.604, 0.325, 0.521]])
_FLAT_GOAL = {
    "small": _B([[0.454, -0.2, 0.271], [0.604, 0.2, 0.521]]),
    "medium": _B([[0.404, -0.25, 0.271], [0.604, 0.25, 0.521]]),
    "large": FLAT_POSE_BOX,
}
GOAL_SIZES = ("small", "medium", "large")


def _key(zeta) -> tuple[float, float]:
    z = tuple(float(round(v, 6)) for v in np.asarray(zeta)[:2])
    if z not in _ZETA_BOXES and z != (0.0, 0.0):
        raise ValueError(f"no workspace box for zeta = {z}; known: {sorted(_ZETA_BOXES)} and (0, 0)")
    return z


def pose_box(zeta) -> np.ndarray:
    """(2, 3) pose box (low, high), m, of an episode whose gripper is oriented to ``zeta`` (2,) rad."""
    z = _key(zeta)
    return FLAT_POSE_BOX if z == (0.0, 0.0) else _ZETA_BOXES[z][0]


def goal_box(zeta, size: str) -> np.ndarray:
    """(2, 3) goal box (low, high), m, for ``zeta`` and size ``small`` / ``medium`` / ``large``."""
    if size not in GOAL_SIZES:
        raise ValueError(f"unknown goal box size {size!r}; choose from {GOAL_SIZES}")
    z = _key(zeta)
    if z == (0.0, 0.0):
        return _FLAT_GOAL[size]
    return _ZETA_BOXES[z][0] if size == "large" else _ZETA_BOXES[z][1 + GOAL_SIZES.index(size)]


#: The union of every orientation's pose box and the zeta = 0 one: a box that cuts no goal of any set out, the
#: AC3 / AC6 pose box on the MultiAC6 goal sets (they start pointing down, whatever the goal's zeta).
UNION_POSE_BOX = np.stack([np.min([b[0][0] for b in _ZETA_BOXES.values()] + [FLAT_POSE_BOX[0]], axis=0),
                           np.max([b[0][1] for b in _ZETA_BOXES.values()] + [FLAT_POSE_BOX[1]], axis=0)])
#: Pose-box rules of an environment: ``zeta`` (the box of the goal's orientation, MultiAC6), ``flat`` (the
#: zeta = 0 box of the authors' AC3 / AC6 code), ``union`` (:data:`UNION_POSE_BOX`).
BOX_RULES = ("zeta", "flat", "union")


def pose_boxes(zetas: np.ndarray) -> np.ndarray:
    """(n, 2, 3) pose boxes for n orientations (n, 2)."""
    return np.stack([pose_box(z) for z in np.asarray(zetas)])


def tcp_rotation(theta: jax.Array) -> jax.Array:
    """TCP rotation (3, 3) for gripper angles theta (2,) or (3,) rad about the TCP's x, y (and z) axes,
    applied to the pointing-down orientation: R_x(pi) R_x(theta_x) R_y(theta_y) R_z(theta_z)."""
    theta = jnp.asarray(theta, jnp.float64)
    r = rot_x(jnp.pi) @ rot_x(theta[0]) @ rot_y(theta[1])
    if theta.shape[0] == 3:
        r = r @ rot_z(theta[2])
    return r


def tcp_quat(theta: jax.Array) -> jax.Array:
    """wxyz quaternion (4,) of :func:`tcp_rotation`."""
    return mat_to_quat(tcp_rotation(theta))
