"""The paper's control step on the JAX engine: :func:`move_tcp`, with :func:`init`, :func:`settle`,
:func:`features` and the dynamic :func:`step`.

A control step (the paper's "move, then settle until still") is quasi-static: the arm's IK solves for the
commanded TCP pose (a command it cannot follow is rejected and reported, the state kept), the gripper moves
along the straight joint-space path to it in sub-steps of at most ``max_substep`` metres /
``max_subrot`` radians at the TCP, and after each sub-step the bar is moved toward static equilibrium by
Newton iterations (:func:`mjx_dlo.sim.statics.newton_step`), warm-started from the last sub-step's equilibrium,
so the bar follows the equilibrium branch the path leads it along (the side a compressed bar buckles to depends
on the path). The last sub-step ends in equilibrium, converged to ``xtol`` and ``ftol``.

The step is split into its parts (:func:`plan`, :func:`start`, :func:`newton_body`, :func:`active`,
:func:`finish`) so that :mod:`mjx_dlo.sim.batch` can pack the Newton loops of many environments.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

from mjx_dlo.sim import flex, implicit, robot, scene, statics
from mjx_dlo.sim.scene import SceneModel
from mjx_dlo.sim.transforms import mat_to_quat, quat_to_mat
from mjx_dlo.sim.types import SimState, joint_path_substeps


def init(model: SceneModel) -> SimState:
    """The bar at rest, held straight, the arm at home (TCP pointing down)."""
    fm = model.flex
    pos, rot = robot.tcp_pose(model.arm, model.home_q)
    return SimState(
        x=fm.x0,
        v=jnp.zeros_like(fm.x0),
        q=model.home_q,
        tcp_pos=pos,
        tcp_quat=mat_to_quat(rot),
        rejected=jnp.zeros((), bool),
        reason=jnp.zeros((), jnp.int32),
        diverged=jnp.zeros((), bool),
        iterations=jnp.zeros((), jnp.int32),
        residual=jnp.zeros((), jnp.float64),
    )


def features(model: SceneModel, state: SimState) -> jax.Array:
    """The 4 feature points (4, 3), m, of the bar in ``state``."""
    return scene.feature_points(model, state.x)


@jax.jit
def settle(model: SceneModel, state: SimState) -> SimState:
    """Bring the bar to static equilibrium with the gripper where it is (e.g. after editing ``x``).

    Differentiable with respect to the model's arrays and ``state.q`` (through the gripper's pose), by the
    implicit function theorem (:mod:`mjx_dlo.sim.implicit`).

    Compiled once per scene structure (the model is an argument of the jitted function), also when called eagerly
    in a Python loop."""
    pos, rot = robot.tcp_pose(model.arm, state.q)
    held = scene.held_positions(model, pos, rot)
    x, info = statics.solve_static(_still(model.flex), _still(state.x), _still(held))
    x = implicit.at_equilibrium(model.flex, _still(x), held)
    return state.replace(x=x, v=jnp.zeros_like(x), iterations=info.iterations, residual=info.residual)


def _still(tree):
    """``tree`` without derivatives: the Newton loops are not differentiated (their result's derivatives come
    from the equilibrium, :mod:`mjx_dlo.sim.implicit`)."""
    return jax.tree.map(jax.lax.stop_gradient, tree)


@jax.jit
def move_tcp(model: SceneModel, state: SimState, pos: jax.Array, quat: jax.Array) -> SimState:
    """The paper's control step: move the TCP to ``pos`` (3,) m, ``quat`` (4,) wxyz, and let the bar settle.

    Pure and jit / vmap-able. Follows the model's options ``model.opt`` (:class:`Options`; for another path,
    ``move_tcp(model.replace(opt=CONVERGED_PATH), ...)``). Compiled once per scene structure and options (the
    model's arrays are arguments of the jitted function, not constants; the options are hashed by value), so
    eager calls in a Python loop reuse one program. A command the arm cannot follow (joint limits, IK error
    over 1 cm, non-finite input), or one after which no equilibrium is found, leaves the state as it was with
    ``rejected`` set and ``reason`` saying why (:data:`REASONS`); ``diverged`` flags a non-finite bar.

    The path is followed by one flat loop of Newton iterations (:func:`mjx_dlo.sim.statics.newton_step`: one
    factorisation of the Hessian, then 1 + ``chord`` steps with it), so that under ``vmap`` the batch costs as
    many iterations as its slowest member. A sub-step ends when a step is shorter than ``xtol_path`` (by
    default 1 m, so after one successful step: a predictor-corrector path), and the state at the next is
    predicted by extrapolating the last two (the first by carrying the gripper's motion down the bar with a
    weight growing linearly from 0 at the clamp to ``carry`` at the top). With ``chord_path`` (the default)
    the steps after one that ends an intermediate sub-step are taken at the next sub-steps' gripper poses, so
    one factorisation serves up to 1 + ``chord`` sub-steps; without it, all 1 + ``chord`` steps are taken at
    the same pose and judged together. The final equilibrium is converged to ``xtol`` and ``ftol``.
    :data:`CONVERGED_PATH` converges every intermediate equilibrium instead (the same final accuracy at about
    twice the Newton iterations: the reference path the defaults are checked against).

    Differentiable (``jax.grad``, ``jax.jacfwd``, under ``vmap``) with respect to ``pos``, ``quat`` and the
    model's arrays: the derivatives are those of the final equilibrium at the commanded pose, by the implicit
    function theorem (:mod:`mjx_dlo.sim.implicit`), not through the Newton iterations; those with respect to
    ``state`` (the path's start, which selects the branch) are zero, and a rejected command's are ``state``'s.
    """
    fixed, before = _still(model), _still(state)
    path = plan(fixed, before, _still(pos), _still(quat))
    body = newton_body(fixed, path)
    loop = jax.lax.while_loop(lambda lp: active(path, lp), body, start(fixed, before, path))
    return differentiable(model, state, finish(fixed, before, path, loop), pos, quat)


def differentiable(model: SceneModel, state: SimState, out: SimState, pos, quat) -> SimState:
    """``out``, the result of a control step from ``state`` to ``pos``, ``quat``, with the derivatives of the
    settled bar (:func:`mjx_dlo.sim.implicit.at_equilibrium` at the commanded pose) and of the TCP pose (the
    command's) with respect to the command and the model's arrays; a rejected command keeps ``state``'s."""
    pos = jnp.asarray(pos, jnp.float64)
    quat = jnp.asarray(quat, jnp.float64)
    quat = quat / jnp.linalg.norm(quat)
    held = scene.held_positions(model, pos, quat_to_mat(quat))
    x = implicit.at_equilibrium(model.flex, _still(out.x), held)
    tcp_pos = _still(out.tcp_pos) + (pos - _still(pos))
    return out.replace(x=jnp.where(out.rejected, state.x, x), tcp_pos=jnp.where(out.rejected, state.tcp_pos, tcp_pos))


@struct.dataclass
class _Path:
    """One control step's joint-space path (per environment): IK result, joint ends, sub-step count."""

    ik: robot.IKResult
    q0: jax.Array
    q1: jax.Array
    n: jax.Array
    budget: jax.Array


def plan(model: SceneModel, state: SimState, pos, quat) -> _Path:
    opts = model.opt
    pos = jnp.asarray(pos, jnp.float64)
    quat = jnp.asarray(quat, jnp.float64)
    res = robot.ik(model.arm, state.q, pos, quat)
    n = joint_path_substeps(model, state.q, res.q, opts.max_substep, opts.max_subrot, opts.max_substeps)
    n = jnp.where(res.ok, n, 0)
    return _Path(ik=res, q0=state.q, q1=res.q, n=n, budget=opts.max_iter * n)


def _pose_at(model, path: _Path, k):
    return robot.tcp_pose(model.arm, path.q0 + k / jnp.maximum(path.n, 1) * (path.q1 - path.q0))


class _Loop(NamedTuple):
    """The state of the flat Newton loop over a control step's sub-steps (per environment).

    Attributes:
      k: () int32 the sub-step being solved (1 .. path.n; past n when the path is done).
      x: (nvert, 3) the current iterate, m.  x_prev: (nvert, 3) the last sub-step's equilibrium, m.
      iterations: () int32 Newton iterations so far.  shift: () the Hessian's current diagonal shift.
      failed: () bool, the last factorisation's step failed (for the shift schedule).
    """

    k: jax.Array
    x: jax.Array
    x_prev: jax.Array
    iterations: jax.Array
    shift: jax.Array
    failed: jax.Array


def start(model: SceneModel, state: SimState, path: _Path) -> _Loop:
    """The loop's first state: the bar carried along with the gripper's first sub-step, weighted from 0 at
    the clamp to ``model.opt.carry`` at the top (a predictor for the first equilibrium; the held layer is set to
    the gripper's pose by the Newton iteration itself)."""
    fm = model.flex
    weight = jnp.linspace(0.0, model.opt.carry, fm.n_layers)[fm.vertex_layer][:, None]
    a, b = _pose_at(model, path, 0), _pose_at(model, path, 1)
    moved = b[0] + (state.x - a[0]) @ (b[1] @ a[1].T).T
    x_start = state.x + weight * (moved - state.x)
    return _Loop(jnp.int32(1), x_start, state.x, jnp.int32(0), jnp.zeros((), jnp.float64), jnp.zeros((), bool))


def active(path: _Path, lp: _Loop) -> jax.Array:
    """() bool: the environment's path is not finished and its iteration budget not spent."""
    return (lp.k <= path.n) & (lp.iterations < path.budget)


def newton_body(model: SceneModel, path: _Path):
    """One Newton iteration of the flat loop over the path's sub-steps (:class:`_Loop` -> :class:`_Loop`).

    One factorisation of the Hessian, then 1 + ``opts.chord`` steps with it (:func:`mjx_dlo.sim.statics.newton_step`).
    With ``opts.chord_path`` each step is judged on its own, and a step that ends an intermediate sub-step is
    followed by the next one at the next sub-step's gripper pose, from the predicted state: one
    factorisation then serves up to 1 + ``chord`` sub-steps."""
    fm, opts = model.flex, model.opt

    def held_at(k):
        p, r = _pose_at(model, path, k)
        return scene.held_positions(model, p, r)

    def judge(k, x, x_prev, x_new, step, force):
        """Advance the sub-step after a step to ``x_new``: (k, x, x_prev)."""
        final = k == path.n
        # The final equilibrium also needs a small net force where the last step started (the force after
        # it is smaller still): in the bar's stiff directions a step under xtol can leave a force of 1e-6 N.
        conv = jnp.where(final, (step <= opts.xtol) & (force <= opts.ftol), step <= opts.xtol_path)
        advance = conv & ~final
        return (jnp.where(conv, k + 1, k), jnp.where(advance, 2.0 * x_new - x_prev, x_new),
                jnp.where(advance, x_new, x_prev))

    def body(lp: _Loop) -> _Loop:
        k, x, x_prev, it, shift, failed_before = lp
        if not opts.chord_path:
            x_new, step, force, failed = statics.newton_step(fm, x, held_at(k), shift, opts.chord)
            k, x, x_prev = judge(k, x, x_prev, x_new, step, force)
        else:
            # The gripper's poses at the sub-steps this iteration can reach, in one batched evaluation of the
            # arm's kinematics (three separate ones cost about 9% of an iteration).
            k0 = k
            helds = jax.vmap(held_at)(jnp.minimum(k0 + jnp.arange(1 + opts.chord), path.n))
            x = x.at[fm.held].set(helds[0])
            factor = statics.newton_factor(fm, x, shift)
            for j in range(1 + opts.chord):
                if j > 0:  # the sub-step may have advanced (or the path ended: then nothing changes)
                    x = x.at[fm.held].set(helds[jnp.minimum(k, path.n) - k0])
                x_new, step, force, failed_j = statics.newton_move(fm, factor, x, shift)
                if j == 0:  # the factorisation's own step: what the shift schedule goes by
                    failed = failed_j
                on = k <= path.n
                moved = judge(k, x, x_prev, x_new, step, force)
                k, x, x_prev = jax.tree.map(lambda a, b, on=on: jnp.where(on, a, b), moved, (k, x, x_prev))
        return _Loop(k, x, x_prev, it + 1, statics.next_shift(shift, failed, failed_before), failed)

    return body


def finish(model: SceneModel, state: SimState, path: _Path, lp: _Loop) -> SimState:
    fm = model.flex
    res = path.ik
    x, iters = lp.x, lp.iterations
    conv = lp.k > path.n
    finite = jnp.all(jnp.isfinite(x))
    inside = jnp.max(jnp.abs(x - fm.x0)) < 5.0
    diverged = res.ok & ~(finite & inside)
    applied = res.ok & ~diverged & conv
    reason = jnp.where(res.ok, jnp.where(applied, 0, len(robot.REASONS)), res.reason).astype(jnp.int32)
    p1, r1 = robot.tcp_pose(model.arm, path.q1)
    keep = lambda new, old: jnp.where(applied, new, old)  # noqa: E731
    return SimState(
        x=keep(x, state.x),
        v=jnp.zeros_like(state.v),
        q=keep(path.q1, state.q),
        tcp_pos=keep(p1, state.tcp_pos),
        tcp_quat=keep(mat_to_quat(r1), state.tcp_quat),
        rejected=~applied,
        reason=reason,
        diverged=diverged,
        iterations=iters,
        residual=keep(statics.residual_force(fm, x), state.residual),
    )


def step(model: SceneModel, state: SimState, q_next: jax.Array) -> SimState:
    """One dynamic step (MuJoCo's ``discrete`` integrator, h = the model's timestep) with the arm moving
    to joint angles ``q_next`` (7,) rad during the step. For dynamics; the control step is quasi-static."""
    p, r = robot.tcp_pose(model.arm, q_next)
    x, v = flex.step(model.flex, state.x, state.v, scene.held_positions(model, p, r))
    return state.replace(x=x, v=v, q=q_next, tcp_pos=p, tcp_quat=mat_to_quat(r))
