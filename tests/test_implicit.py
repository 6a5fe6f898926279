"""Derivatives of the settled bar (mjx_dlo.sim.implicit) against central finite differences of the converged
static solve, which involve no derivative code, on bent bars away from buckling and under vmap."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_dlo import sim
from mjx_dlo.sim import beam, implicit, scene, statics
from mjx_dlo.sim.transforms import axis_angle_to_mat, mat_to_quat, quat_to_mat

#: Central-difference step: pose in m and rad, Young's modulus in Pa, mass in kg, Poisson's ratio.
H_POSE, H_YOUNG, H_MASS, H_POISSON = 1e-5, 10.0, 1e-6, 1e-6
REL = 1e-5  # the bound on the relative error


@pytest.fixture(scope="module")
def tight(model):
    """The scene with the final equilibrium converged to round-off, and two bent bars (a batch)."""
    m = model.replace(opt=model.opt.replace(xtol=1e-13, ftol=1e-10, max_iter=200))
    s0 = sim.init(m)
    moves = jnp.array([[0.04, 0.02, -0.03], [-0.03, -0.04, -0.02]])
    states = jax.vmap(lambda d: sim.move_tcp(m, s0, s0.tcp_pos + d, s0.tcp_quat))(moves)
    assert not np.any(np.asarray(states.rejected))
    return m, states


def _solved_features(m, x, pos, rot):
    """Feature points (4, 3) of the converged solve with the gripper at (pos, rot), warm-started at x."""
    held = scene.held_positions(m, pos, rot)
    y, info = statics.solve_static(m.flex, x, held, xtol=1e-13, max_iter=100)
    return scene.feature_points(m, y)


def _relative(a, b) -> float:
    a, b = np.asarray(a), np.asarray(b)
    return float(np.abs(a - b).max() / np.abs(b).max())


def _command(s, u):
    """The TCP pose (pos (3,), rot (3, 3)) ``u`` = (translation, rotation vector) (6,) away from ``s``'s."""
    angle = jnp.linalg.norm(u[3:])
    return s.tcp_pos + u[:3], quat_to_mat(s.tcp_quat) @ axis_angle_to_mat(u[3:] / angle, angle)


def test_pose_jacobian_equals_finite_differences(tight):
    """d features / d (TCP position, rotation vector) through sim.move_tcp, vmapped over two bent bars."""
    m, states = tight
    dq = jnp.array([0.01, -0.005, -0.004, 0.02, -0.03, 0.01])  # the command: 1 cm and 2 degrees further

    def features(s, u):
        pos, rot = _command(s, u)
        return sim.features(m, sim.move_tcp(m, s, pos, mat_to_quat(rot)))

    def fd(s):
        moved = sim.move_tcp(m, s, *(lambda p, r: (p, mat_to_quat(r)))(*_command(s, dq)))
        at = lambda u: _solved_features(m, moved.x, *_command(s, u))  # noqa: E731
        return jnp.stack([(at(dq + H_POSE * e) - at(dq - H_POSE * e)) / (2 * H_POSE) for e in jnp.eye(6)], -1)

    jac = jax.jit(jax.vmap(jax.jacfwd(features, argnums=1), in_axes=(0, None)))(states, dq)  # (2, 4, 3, 6)
    ref = jax.jit(jax.vmap(fd))(states)
    assert jac.shape == ref.shape == (2, 4, 3, 6)
    assert _relative(jac, ref) <= REL, _relative(jac, ref)
    assert np.abs(np.asarray(ref)).max() > 0.1  # the top feature point follows the gripper


def test_feature_jacobian_equals_finite_differences(tight):
    """sim.feature_jacobian (the servo's J) at a settled state: central differences of the converged solve, vmapped."""
    m, states = tight

    def fd(s):
        rot = quat_to_mat(s.tcp_quat)
        at = lambda p: _solved_features(m, s.x, p, rot)  # noqa: E731
        return jnp.stack([(at(s.tcp_pos + H_POSE * e) - at(s.tcp_pos - H_POSE * e)) / (2 * H_POSE)
                          for e in jnp.eye(3)], -1)

    jac = jax.jit(jax.vmap(sim.feature_jacobian, in_axes=(None, 0)))(m, states)
    ref = jax.jit(jax.vmap(fd))(states)
    assert jac.shape == ref.shape == (2, 4, 3, 3)
    assert _relative(jac, ref) <= REL, _relative(jac, ref)


def test_material_derivatives_equal_finite_differences(tight):
    """d features / d Young's modulus, / d Poisson's ratio and / d the bar's mass through sim.settle, vmapped over
    two bent bars; and the recombined stiffness of another Poisson's ratio is the one MuJoCo compiles."""
    m, states = tight

    def features(s, young, mass):
        mm = implicit.with_material(m, young=young, mass=mass)
        return sim.features(mm, sim.settle(mm, s))

    young, mass = m.params.young, m.params.mass
    d_young = jax.vmap(jax.jacfwd(features, argnums=1), in_axes=(0, None, None))(states, young, mass)
    d_mass = jax.vmap(jax.jacfwd(features, argnums=2), in_axes=(0, None, None))(states, young, mass)

    def fd(s, which, h):
        def at(v):
            mm = implicit.with_material(m, **{which: v})
            return sim.features(mm, sim.settle(mm, s))
        v = young if which == "young" else mass
        return (at(v + h) - at(v - h)) / (2 * h)

    fd_young = jax.vmap(lambda s: fd(s, "young", H_YOUNG))(states)
    fd_mass = jax.vmap(lambda s: fd(s, "mass", H_MASS))(states)
    assert _relative(d_young, fd_young) <= REL, _relative(d_young, fd_young)
    assert _relative(d_mass, fd_mass) <= REL, _relative(d_mass, fd_mass)

    def at_poisson(s, nu):
        mm = implicit.with_material(m, poisson=nu)
        return sim.features(mm, sim.settle(mm, s))

    nu = m.params.poisson
    d_nu = jax.vmap(jax.jacfwd(at_poisson, argnums=1), in_axes=(0, None))(states, nu)
    h = H_POISSON
    fd_nu = jax.vmap(lambda s: (at_poisson(s, nu + h) - at_poisson(s, nu - h)) / (2 * h))(states)
    assert _relative(d_nu, fd_nu) <= REL, _relative(d_nu, fd_nu)
    assert np.abs(np.asarray(fd_nu)).max() > 1e-3  # Poisson's ratio moves the markers
    compiled, recombined = sim.load(poisson=0.4).flex, implicit.with_material(m, poisson=0.4).flex
    for k in ("stiffness", "pair_stiffness"):
        assert _relative(getattr(recombined, k), getattr(compiled, k)) < 1e-12, k
    # a stiffer bar sags less: the sag is inversely proportional to E, so E dF/dE = -(F - F_weightless)
    assert np.abs(np.asarray(d_young)).max() * young > 1e-5


def test_reverse_mode_equals_finite_differences(tight):
    """jax.grad of a squared feature error through sim.move_tcp, with respect to the commanded position, equals
    central differences of that error over converged solves; with respect to the previous state's bar it is
    zero (the equilibrium does not depend on the warm start)."""
    m, states = tight
    s = jax.tree.map(lambda a: a[0], states)
    goal = sim.features(m, s) + 0.01
    pos = s.tcp_pos + jnp.array([0.01, 0.0, -0.01])

    def loss(x, p):
        return jnp.sum((sim.features(m, sim.move_tcp(m, s.replace(x=x), p, s.tcp_quat)) - goal) ** 2)

    d_x, d_pos = jax.jit(jax.grad(loss, argnums=(0, 1)))(s.x, pos)
    moved = sim.move_tcp(m, s, pos, s.tcp_quat)
    rot = quat_to_mat(s.tcp_quat)
    at = jax.jit(lambda p: jnp.sum((_solved_features(m, moved.x, p, rot) - goal) ** 2))
    fd = jnp.stack([(at(pos + H_POSE * e) - at(pos - H_POSE * e)) / (2 * H_POSE) for e in jnp.eye(3)])
    assert _relative(d_pos, fd) <= REL, (d_pos, fd)
    assert float(jnp.abs(d_x).max()) == 0.0


def test_smallest_eigenvalue_reports_buckling(model):
    """H's smallest eigenvalue by inverse iteration equals the dense one, and pushing the weightless bar straight
    down toward its buckling onset (about 32.7 mm on this mesh) it falls toward zero (the derivatives, H^-1
    times a force, grow as its inverse); past the onset the factorisation fails and it is NaN.
    The eager calls in the loop compile at most one program each (none where an earlier test compiled it)."""
    fm = model.flex.replace(gravity=jnp.zeros(3))
    onset = beam.buckling_onset(model, step=2e-3)
    held = fm.x0[fm.held]
    lams, x = [], fm.x0
    programs = statics.solve_static._cache_size(), implicit.smallest_eigenvalue._cache_size()
    for drop in (0.0, 0.5 * onset["drop"], onset["drop"] - 5e-4, onset["drop"] + 2e-3):
        x = statics.solve_static(fm, x, held.at[:, 2].add(-drop), xtol=1e-11, max_iter=100)[0]
        lams.append(float(implicit.smallest_eigenvalue(fm, x)))
    grown = statics.solve_static._cache_size() - programs[0], implicit.smallest_eigenvalue._cache_size() - programs[1]
    assert max(grown) <= 1, grown
    rest, half, near, past = lams
    assert rest == pytest.approx(onset["lowest_at_rest"], rel=1e-6), lams
    assert rest > half > near > 0.0, lams
    assert near < 0.05 * rest, lams
    assert np.isnan(past), lams
