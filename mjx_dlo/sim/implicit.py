"""Derivatives of the settled bar by the implicit function theorem, not through the Newton iterations.

At a static equilibrium x* the net force on the free vertices is zero, r(x*, theta) = 0, for the held positions
and the material theta. Differentiating, H dx* = dr/dtheta dtheta with H the potential's exact Hessian over the
free vertices, so one solve with the block Cholesky factor of H (the one a Newton step uses,
:func:`mjx_dlo.sim.statics.newton_factor`) gives the tangent of x*, whatever the path that found it.

    x = at_equilibrium(fm, jax.lax.stop_gradient(x_settled), held)   # value x_settled, derivatives by the IFT
    jax.jacfwd(lambda p: sim.features(model, sim.move_tcp(model, s, p, quat)))(pos)   # (4, 3, 3)

:func:`mjx_dlo.sim.move_tcp` and :func:`mjx_dlo.sim.settle` attach these derivatives to their result, so
``jax.grad``, ``jax.jacfwd`` and ``jax.vmap`` of them work with respect to the commanded pose and the scene's
differentiable arrays (:func:`with_material`: Young's modulus, Poisson's ratio, the bar's mass, gravity). The
equilibrium branch a path selects is a discrete choice: its derivative is zero, and the derivative is that of
the branch the state is on. Near a buckling point H is nearly singular and the derivative grows without bound:
:func:`smallest_eigenvalue` of H says how close (N/m; 0 at the bifurcation).
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from mjx_dlo.sim import flex, scene, statics
from mjx_dlo.sim.scene import SceneModel
from mjx_dlo.sim.transforms import quat_to_mat
from mjx_dlo.sim.types import SimState


def _residual(fm: flex.FlexModel, x: jax.Array, held: jax.Array) -> jax.Array:
    """Net force on the free vertices (n_free_layers, 3 n_per), N, with the clamped vertices at rest and the held
    ones at ``held``."""
    y = x.at[fm.pinned].set(fm.x0[fm.pinned]).at[fm.held].set(held)
    f = flex.on_free(fm, flex.elastic_force(fm, y) + flex.gravity_force(fm))
    return f.reshape(fm.n_free_layers, fm.block)


@jax.custom_jvp
def at_equilibrium(fm: flex.FlexModel, x: jax.Array, held: jax.Array) -> jax.Array:
    """``x`` (nvert, 3) m, an equilibrium of the bar with its held vertices at ``held`` (n_held, 3) m, returned as it
    is; its derivatives with respect to ``fm``'s arrays and ``held`` are those of the equilibrium (implicit
    function theorem), and none flow into ``x`` (pass it through ``jax.lax.stop_gradient``)."""
    return x


@at_equilibrium.defjvp
def _at_equilibrium_jvp(primals, tangents):
    fm, x, held = primals
    dfm, _, dheld = tangents
    _, dr = jax.jvp(lambda f, h: _residual(f, x, h), (fm, held), (dfm, dheld))
    factor = statics.newton_factor(fm, x, jnp.zeros((), x.dtype))
    dfree = flex.block_solve(factor, dr).reshape(-1, 3)
    dx = jnp.zeros_like(x).at[fm.pinned].set(dfm.x0[fm.pinned]).at[fm.free].set(dfree)
    return x, dx.at[fm.held].set(dheld)


@functools.partial(jax.jit, static_argnames=("iterations",))
def smallest_eigenvalue(fm: flex.FlexModel, x: jax.Array, iterations: int = 30) -> jax.Array:
    """() the smallest eigenvalue of H over the free vertices at ``x`` (nvert, 3), N/m, by inverse iteration with
    H's block Cholesky factor (one factorisation, ``iterations`` block solves): positive while the equilibrium
    is stable, toward 0 at a buckling point, where the derivatives of :func:`at_equilibrium` (H^-1 times a
    force) grow as its inverse; NaN past it (H not positive definite). Compiled once per bar structure and
    ``iterations``."""
    factor = statics.newton_factor(fm, x, jnp.zeros((), x.dtype))
    u = jax.random.normal(jax.random.PRNGKey(0), (fm.n_free_layers, fm.block), x.dtype)

    mask = fm.free_dofs if fm.masked else 1.0  # held dofs (unit rows of the factor) are not the bar's

    def body(_, u):
        v = flex.block_solve(factor, u) * mask
        return v / jnp.linalg.norm(v)

    u = jax.lax.fori_loop(0, iterations, body, u * mask / jnp.linalg.norm(u * mask))
    return 1.0 / jnp.sum(u * flex.block_solve(factor, u))


def lame(young, poisson):
    """(lambda, mu), Pa: the Lame parameters of Young's modulus ``young`` (Pa) and Poisson's ratio ``poisson``."""
    return young * poisson / ((1.0 + poisson) * (1.0 - 2.0 * poisson)), young / (2.0 * (1.0 + poisson))


#: The Poisson's ratios the stiffness basis is compiled at (:func:`lame_basis`).
_BASIS_POISSON = (0.2, 0.4)


@functools.cache
def lame_basis(params: scene.SceneParams) -> dict[str, np.ndarray]:
    """The bar's stiffness arrays as ``lambda * A + mu * B`` (MuJoCo's flex stiffness is linear in the two Lame
    parameters): {"stiffness": (A, B), "pair_stiffness": (A, B)} per unit Lame parameter, from two MuJoCo
    compilations of the scene of ``params`` at the Poisson's ratios :data:`_BASIS_POISSON` (cached), and
    "scene_hash", that of the scene :func:`mjx_dlo.sim.load` builds from ``params``."""
    with jax.ensure_compile_time_eval():  # constants, also when first asked for inside a jitted function
        built = [scene.load(dataclasses.replace(params, poisson=nu)).flex for nu in _BASIS_POISSON]
        inv = np.linalg.inv(np.array([lame(params.young, nu) for nu in _BASIS_POISSON]))
        out = {k: tuple(np.tensordot(inv, np.stack([np.asarray(getattr(f, k)) for f in built]), axes=1))
               for k in ("stiffness", "pair_stiffness")}
        return {**out, "scene_hash": scene.load(params).scene_hash}


def with_material(model: SceneModel, young: jax.Array | float | None = None, mass: jax.Array | float | None = None,
                  gravity: jax.Array | None = None, poisson: jax.Array | float | None = None) -> SceneModel:
    """``model`` with another Young's modulus ``young`` (Pa), Poisson's ratio ``poisson``, total bar mass ``mass``
    (kg) or ``gravity`` (3,) m/s^2, as differentiable arrays. The elastic stiffness scales with E; a new
    Poisson's ratio recombines it from its Lame basis (:func:`lame_basis`, two MuJoCo compilations of the
    scene the first time, so only for a scene :func:`mjx_dlo.sim.load` builds from ``model.params``). The
    vertex masses scale with the total. ``model.params`` still names the compiled values."""
    fm = model.flex
    if poisson is not None:
        basis = lame_basis(model.params)
        if basis["scene_hash"] != model.scene_hash:
            raise ValueError("this model is not the scene sim.load builds from its params (another scene file?): "
                             "its Poisson's ratio cannot be changed")
        e = model.params.young if young is None else jnp.asarray(young, jnp.float64)
        la, mu = lame(e, jnp.asarray(poisson, jnp.float64))
        fm = fm.replace(stiffness=_combine(basis["stiffness"], la, mu))
        if not fm.tetwise:
            pair = _combine(basis["pair_stiffness"], la, mu)
            fm = fm.replace(pair_stiffness=pair, pair_root=flex.pair_root(fm, jax.lax.stop_gradient(pair)))
    elif young is not None:
        ratio = jnp.asarray(young, jnp.float64) / model.params.young
        fm = fm.replace(stiffness=fm.stiffness * ratio)
        if not fm.tetwise:
            fm = fm.replace(pair_stiffness=fm.pair_stiffness * ratio, pair_root=fm.pair_root * jnp.sqrt(ratio))
    if mass is not None:
        fm = fm.replace(mass=fm.mass * (jnp.asarray(mass, jnp.float64) / model.params.mass))
    if gravity is not None:
        fm = fm.replace(gravity=jnp.asarray(gravity, jnp.float64).reshape(3))
    return model.replace(flex=fm)


def _combine(ab: tuple, la, mu):
    return la * ab[0] + mu * ab[1]


def feature_jacobian(model: SceneModel, state: SimState) -> jax.Array:
    """(4, 3, 3) d(feature point i, axis a) / d(TCP position, axis b), m/m, of the bar settled in ``state`` (an
    equilibrium at its own TCP pose, as every control step leaves it): how the settled feature points move
    per metre of TCP translation at fixed orientation (one factorisation and three block solves,
    :func:`at_equilibrium`). Near a buckling point it grows as 1 / :func:`smallest_eigenvalue`."""
    rot = quat_to_mat(state.tcp_quat / jnp.linalg.norm(state.tcp_quat))
    x = jax.lax.stop_gradient(state.x)

    def points(pos):
        return scene.feature_points(model, at_equilibrium(model.flex, x, scene.held_positions(model, pos, rot)))

    return jax.jacfwd(points)(state.tcp_pos)
