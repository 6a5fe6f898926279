"""Static equilibrium of the bar: damped Newton iterations on the flex energy (:mod:`mjx_dlo.sim.flex`).

Each iteration factorises the exact Hessian (plus a shift past buckling points) with the block-tridiagonal
Cholesky factorisation and takes 1 + ``chord`` steps with that factor, each scaled by an exact line search on
the quartic line energy. All functions are pure, float64, and ``jit`` / ``vmap``-able.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from mjx_dlo.sim import flex

#: Largest vertex displacement one Newton step may take, m (a trust cap near buckling points).
MAX_STEP = 0.05
#: Step lengths (multiples of the Newton step) tried by :func:`newton_move`: the longer ones only while the
#: Hessian is shifted, then the backtracking ones.
_LONGER = np.array([1.0, 3.0, 9.0])
_BACKTRACK = 0.5 ** np.arange(1, 5)


def newton_step(
    fm: flex.FlexModel, x: jax.Array, held: jax.Array, shift: jax.Array, chord: int = 1
) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """One (Levenberg-Marquardt damped) Newton iteration toward static equilibrium.

    Factorises H + shift I, with H the exact Hessian of :func:`mjx_dlo.sim.flex.energy` (block-tridiagonal
    Cholesky), and takes 1 + ``chord`` steps with that one factor: each solves (H + shift I) dx = f_free at the current
    positions, caps the step at :data:`MAX_STEP`, and takes it, scaled to the energy's minimum along it, if
    that lowers the energy (Armijo), else the longest of 1/2 ... 1/16 of it that does (with a shift: whichever
    of 1/16 ... 1, 3 or 9 times it lowers the energy most), else stays put (:func:`newton_move`). Assembling
    and factorising H costs about three times a step, and a step with a slightly old factor does nearly as
    well as a fresh one, so the chord steps make an iteration cheaper per unit of progress. (:func:`newton_factor` and
    :func:`newton_move` are its two parts.)

    With ``shift = 0`` this is Newton's method (quadratic convergence). Past a buckling point the exact
    Hessian is indefinite and its factorisation fails; after a failed or rejected first step the caller
    retries with a larger shift (:func:`next_shift`), which shortens the step and steers it along the
    buckling mode.

    Args:
      x: (nvert, 3) positions, m.  held: (n_held, 3) gripper-held vertex positions, m.  shift: () N/m.
      chord: extra steps with the same factorisation (static).
    Returns:
      (x, step, force, failed): new positions (nvert, 3); the largest vertex displacement of the last step
      taken, m, and the largest net force on a free vertex where that step started, N (both inf when the
      first step was not taken: then ``failed`` is True). Near a minimum a Newton step cuts the net force by
      orders of magnitude, so ``force`` bounds, in practice, the net force the step leaves, at no extra
      force evaluation (:func:`mjx_dlo.sim.move_tcp`'s ``ftol``).
    """
    x = x.at[fm.held].set(held)
    factor = newton_factor(fm, x, shift)
    x, step, force, failed = newton_move(fm, factor, x, shift)
    for _ in range(chord):
        x2, step2, force2, failed2 = newton_move(fm, factor, x, shift)
        keep = failed | failed2  # a rejected chord step leaves the first step's result
        x = jnp.where(keep, x, x2)
        step = jnp.where(keep, step, step2)
        force = jnp.where(keep, force, force2)
    return x, step, force, failed


def newton_factor(fm: flex.FlexModel, x: jax.Array, shift: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The factor of H + shift I at ``x`` (nvert, 3) m (held layer in place) for :func:`newton_move`:
    :func:`mjx_dlo.sim.flex.block_cholesky` of the exact Hessian's blocks (NaN where not positive definite)."""
    diag, upper = flex.hessian_blocks(fm, x, 1.0)
    return flex.block_cholesky(diag + shift * jnp.eye(fm.block), upper)


def newton_move(
    fm: flex.FlexModel, factor: tuple[jax.Array, jax.Array], x: jax.Array, shift: jax.Array
) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """One step of :func:`newton_step` with a given ``factor`` (:func:`newton_factor`, of this ``x`` or of a
    nearby one) from ``x`` (nvert, 3) m, the held layer in place.

    Returns (x, step, force, failed) as :func:`newton_step` for this one step: the positions after it (``x``
    itself when it is not taken), its largest vertex displacement (m), the largest net force on a free vertex
    at ``x`` (N) (both inf when the step is not taken), and whether it was not taken (a failed factor, not a
    descent direction, or no energy decrease)."""
    free, nf, nb = fm.free, fm.n_free_layers, fm.block
    g, t = flex.edge_tensions(fm, x)
    f = flex.on_free(fm, flex.net_force(fm, g, t))
    dx = flex.block_solve(factor, f.reshape(nf, nb)).reshape(-1, 3)
    dx = dx * jnp.minimum(1.0, MAX_STEP / (jnp.max(jnp.abs(dx)) + 1e-300))
    slope = jnp.sum(f * dx)  # -dE/dalpha at alpha = 0, > 0 for a descent direction
    dx = jnp.where(jnp.isfinite(slope), dx, 0.0)
    e0, coef = flex.line_energy(fm, x, g, t, jnp.zeros_like(x).at[free].set(dx))
    # Step lengths (multiples of dx): while the Hessian is shifted, 1, 3 and 9 (within MAX_STEP), the one
    # that lowers the energy most: a shifted step walks along a buckling mode (where the energy keeps
    # falling), and the longer ones speed that walk up. Unshifted, the minimiser of the energy along dx
    # within 1/16 ... 2 when it lowers the energy at least as much as the full step: about 1 for a Newton step
    # near a minimum (quadratic convergence is kept), and a better scale for a chord step, whose factor is from
    # another pose. Either kind backtracks to the longest of 1/2 ... 1/16 that passes when those fail (a step
    # past a buckling point often overshoots). The line energy is an exact quartic, so each length costs a
    # few scalar operations. (From the same 1,536 starts, 13% fewer Newton iterations per control step than
    # 1, 3, 9 alone, the same branches; ``benchmarks/RESULTS.md``, "Line search".)
    cap = MAX_STEP / (jnp.max(jnp.abs(dx)) + 1e-300)
    longer = jnp.where(shift > 0, jnp.maximum(jnp.minimum(_LONGER, cap), 1.0), 1.0)
    best_u = jnp.where(shift > 0, 1.0, line_minimiser(coef, _BACKTRACK[-1], jnp.minimum(2.0, cap)))
    alphas = jnp.concatenate([longer, best_u[None], _BACKTRACK])
    drop = alphas * (coef[0] + alphas * (coef[1] + alphas * (coef[2] + alphas * coef[3])))
    ok = drop <= -1e-4 * alphas * slope + 1e-13 * (1.0 + jnp.abs(e0))
    # Shifted: the lowest energy that passes. Unshifted: the line minimum (index n_long) when it passes and is no
    # worse than the full step, else the first that passes (the full step before the backtracking ones).
    n_long = len(_LONGER)
    unshifted = jnp.where(ok[n_long] & (drop[n_long] <= drop[0]), n_long, jnp.argmax(ok))
    best = jnp.where(shift > 0, jnp.argmin(jnp.where(ok, drop, jnp.inf)), unshifted)
    failed = ~(jnp.isfinite(slope) & (slope > 0) & jnp.any(ok))
    dx = alphas[best] * dx
    step = jnp.where(failed, jnp.inf, jnp.max(jnp.abs(dx)))
    force = jnp.where(failed, jnp.inf, jnp.max(jnp.abs(f)))
    return jnp.where(failed, x, x.at[free].add(dx)), step, force, failed


def line_minimiser(coef: jax.Array, lo: float, hi: jax.Array, iterations: int = 6) -> jax.Array:
    """The step length a in [lo, hi] nearest 1 where the quartic line energy a (c1 + a (c2 + a (c3 + a c4)))
    (:func:`mjx_dlo.sim.flex.line_energy`'s ``coef``) is stationary: Newton's method on its derivative from a = 1, each
    iterate kept where the curvature is not positive. () float."""
    c1, c2, c3, c4 = coef
    a = jnp.ones((), coef.dtype)
    for _ in range(iterations):
        slope = c1 + a * (2.0 * c2 + a * (3.0 * c3 + a * 4.0 * c4))
        curv = 2.0 * c2 + a * (6.0 * c3 + a * 12.0 * c4)
        a = jnp.clip(jnp.where(curv > 0, a - slope / curv, a), lo, hi)
    return jnp.where(jnp.isfinite(a), a, 1.0)


def next_shift(shift: jax.Array, failed: jax.Array, failed_before: jax.Array) -> jax.Array:
    """Hessian shift (N/m) for the next Newton iteration.

    x4 (at least 10) after a failed factorisation; kept after the first success that follows a failure;
    divided by 8 after further successes (0 below 1e-2). This stays within a small factor above the magnitude
    of the most negative curvature, where steps along the buckling mode are largest.
    """
    grown = jnp.maximum(4.0 * shift, 10.0)
    shrunk = jnp.where(shift < 1e-2, 0.0, 0.125 * shift)
    return jnp.where(failed, grown, jnp.where(failed_before, shift, shrunk))


@struct.dataclass
class SolveInfo:
    """Convergence report of :func:`solve_static`.

    Attributes:
      iterations: () int32 Newton iterations used.
      residual: () largest net force on a free vertex at the returned state, N.
      step: () largest vertex displacement of the last Newton step, m.
      converged: () bool, the displacement tolerance was met within the iteration budget.
    """

    iterations: jax.Array
    residual: jax.Array
    step: jax.Array
    converged: jax.Array


def residual_force(fm: flex.FlexModel, x: jax.Array) -> jax.Array:
    """Largest net (elastic + gravity) force on a free vertex, N: zero at static equilibrium."""
    return jnp.max(jnp.abs(flex.on_free(fm, flex.elastic_force(fm, x) + flex.gravity_force(fm))))


@functools.partial(jax.jit, static_argnames=("max_iter",))
def solve_static(
    fm: flex.FlexModel,
    x: jax.Array,
    held: jax.Array,
    *,
    xtol: float = 1e-8,
    max_iter: int = 50,
) -> tuple[jax.Array, SolveInfo]:
    """Static equilibrium of the bar with the held layer at ``held``, by :func:`newton_step` iterations.

    Warm-started at ``x`` (the previous equilibrium: the branch it is on decides which way a compressed
    bar buckles). Compiled once per bar structure and ``max_iter`` (the bar's arrays and ``xtol`` are
    arguments), so eager calls in a Python loop reuse one program.

    Args:
      x: (nvert, 3) starting positions, m.  held: (n_held, 3) gripper-held vertex positions, m.
      xtol: stop when the largest vertex displacement of a Newton step is below this, m.
      max_iter: iteration budget (the loop is a ``while_loop``; under ``vmap`` it runs until all converge).
    Returns:
      (x, info): the equilibrium positions (nvert, 3) and a :class:`SolveInfo`.
    """
    x = x.at[fm.pinned].set(fm.x0[fm.pinned])

    def body(carry):
        x, it, _, shift, failed_before = carry
        x, step, _, failed = newton_step(fm, x, held, shift)
        return x, it + 1, step, next_shift(shift, failed, failed_before), failed

    def not_done(carry):
        _, it, step, _, _ = carry
        return (step > xtol) & (it < max_iter)

    inf, zero, no = jnp.asarray(jnp.inf, x.dtype), jnp.zeros((), x.dtype), jnp.zeros((), bool)
    init = (x.at[fm.held].set(held), jnp.int32(0), inf, zero, no)
    x, it, step, _, _ = jax.lax.while_loop(not_done, body, init)
    return x, SolveInfo(iterations=it, residual=residual_force(fm, x), step=step, converged=step <= xtol)
