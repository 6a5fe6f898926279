"""The pure-JAX flex engine (mjx_dlo.sim.flex) against MuJoCo's C engine, autodiff and dense linear algebra.

Two MuJoCo models serve as the reference:
  * a bar-only model compiled from ``assets/dlo.xml`` with both end layers pinned (every vertex between
    them is a free body with 3 slide joints, so MuJoCo's dofs are exactly the JAX free vertices), and
  * the full scene ``model.mj_model`` (the top layer on the Panda's hand), compared on the free-vertex dofs
    given by ``mujoco_backend.vertex_dofs``.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mjx_dlo import sim
from mjx_dlo.sim import beam, flex, robot, scene, statics
from mjx_dlo.sim import mujoco as mujoco_backend
from mjx_dlo.sim.transforms import mat_to_quat, rot_x, rot_y

N_STATES = 6  # random deformed, moving states per force check
FORCE_RTOL = 1e-9


def rel_err(a, b) -> float:
    """max |a - b| / max |b|."""
    a, b = np.asarray(a), np.asarray(b)
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


def mj_warnings(d: mujoco.MjData) -> int:
    return int(sum(w.number for w in d.warning))


# --------------------------------------------------------------------------- bar-only reference model


class Bar:
    """The paper's bar alone, both end layers pinned; JAX FlexModel extracted from the same MjModel."""

    def __init__(self):
        p = scene.SceneParams().resolved()
        root = scene._dlo_root(p, scene.ASSETS / "dlo.xml")
        fc = root.find(".//flexcomp")
        top = ET.SubElement(fc, "pin")
        n, last = p.section_nodes - 1, p.layers - 1
        top.set("gridrange", f"0 0 {last} {n} {n} {last}")
        root.insert(0, ET.Element("option", timestep="0.005", integrator="discrete", solver="Newton",
                                  iterations="5000", tolerance="1e-13", gravity="0 0 -9.81"))
        self.m = mujoco.MjModel.from_xml_string(ET.tostring(root, encoding="unicode"))
        d = mujoco.MjData(self.m)
        mujoco.mj_forward(self.m, d)
        self.order = scene._layer_order(d.flexvert_xpos, p)
        self.fm = scene._flex_model(self.m, self.order, p)
        # qpos (= dof) addresses of each JAX vertex's 3 slide joints, -1 for the pinned ones.
        self.dofs = -np.ones((len(self.order), 3), dtype=int)
        for j, i in enumerate(self.order):
            b = self.m.flex_vertbodyid[i]
            if b > 0:
                assert self.m.body_jntnum[b] == 3 and self.m.body_parentid[b] == 0
                self.dofs[j] = self.m.jnt_qposadr[self.m.body_jntadr[b]] + np.arange(3)
        self.free = self.dofs[:, 0] >= 0
        self.body_pos = self.m.body_pos[self.m.flex_vertbodyid[self.order]]

    def set_state(self, d: mujoco.MjData, x: np.ndarray, v: np.ndarray) -> None:
        d.qpos[self.dofs[self.free]] = x[self.free] - self.body_pos[self.free]
        d.qvel[self.dofs[self.free]] = v[self.free]

    def positions(self, d: mujoco.MjData) -> np.ndarray:
        mujoco.mj_kinematics(self.m, d)
        mujoco.mj_flex(self.m, d)
        return d.flexvert_xpos[self.order].copy()

    def velocities(self, d: mujoco.MjData) -> np.ndarray:
        v = np.zeros((len(self.order), 3))
        v[self.free] = d.qvel[self.dofs[self.free]]
        return v


@pytest.fixture(scope="module")
def bar() -> Bar:
    b = Bar()
    fm = b.fm
    # The layout the JAX engine assumes: free vertices exactly between the two pinned layers.
    assert b.m.nv == 3 * fm.n_per * fm.n_free_layers
    assert np.all(b.free[fm.free]) and not np.any(b.free[: fm.n_per]) and not np.any(b.free[fm.held])
    return b


def random_state(fm: flex.FlexModel, rng: np.random.Generator, dx: float = 0.01, dv: float = 0.2):
    """Rest shape with the free vertices perturbed by N(0, dx) m and moving at N(0, dv) m/s."""
    x = np.asarray(fm.x0).copy()
    v = np.zeros_like(x)
    moving = free_vertices(fm)
    x[moving] += rng.normal(0.0, dx, (len(moving), 3))
    v[moving] = rng.normal(0.0, dv, (len(moving), 3))
    return x, v


@pytest.fixture(scope="module", params=["paper", "5x9", "authors", "5x9-authors"])
def any_mesh(request, model):
    """The default scene, one whose 5 x 5 section the engine handles tet by tet (``FlexModel.tetwise``, blocks
    above ``UNROLL_MAX_BLOCK`` factorised by LAPACK), the authors' mesh and attachment (centre nodes outside
    the layers; the top layer partly held, ``FlexModel.masked``), and the authors' attachment on the 5 x 5
    section (masked and LAPACK-factorised blocks together: the converged bar's path with that grasp)."""
    if request.param == "paper":
        return model
    if request.param == "authors":
        m = scene.load(mesh="authors", attachment="authors")
        assert m.flex.tetwise and m.flex.masked and m.flex.x0.shape[0] > m.flex.n_layers * m.flex.n_per
        return m
    mesh, _, attachment = request.param.partition("-")
    m = scene.load(mesh=mesh, attachment=attachment or "top")
    assert m.flex.tetwise and m.flex.block > flex.UNROLL_MAX_BLOCK and m.flex.masked == bool(attachment)
    return m


def free_vertices(fm: flex.FlexModel) -> np.ndarray:
    """The vertices that move: neither pinned nor held."""
    return np.setdiff1d(np.arange(fm.x0.shape[0]), [*fm.pinned_ids, *fm.held_ids])


def free_dofs(fm: flex.FlexModel) -> np.ndarray:
    """Positions of the moving vertices' dofs in the blocks' flattened (n_free_layers * 3 n_per) vector."""
    return np.flatnonzero(fm.free_dofs.reshape(-1))


@pytest.fixture(scope="module")
def jfuncs():
    """jit-compiled engine functions (the FlexModel is an argument, so one compile per model shape)."""
    return {
        "elastic": jax.jit(flex.elastic_force),
        "damping": jax.jit(flex.damping_force),
        "gravity": jax.jit(flex.gravity_force),
        "energy": jax.jit(flex.energy),
        "grad": jax.jit(jax.grad(flex.energy, argnums=1)),
        "hessian": jax.jit(jax.hessian(flex.energy, argnums=1)),
        "blocks": jax.jit(flex.hessian_blocks, static_argnums=2),
        "matvec": jax.jit(flex.hessian_matvec),
        "step": jax.jit(flex.step),
    }


# --------------------------------------------------------------------------- forces vs MuJoCo


def test_forces_match_mujoco_bar_only(bar, jfuncs):
    rng = np.random.default_rng(0)
    d = mujoco.MjData(bar.m)
    fm = bar.fm
    for _ in range(N_STATES):
        x, v = random_state(fm, rng)
        bar.set_state(d, x, v)
        mujoco.mj_forward(bar.m, d)
        np.testing.assert_allclose(bar.positions(d), x, atol=1e-12)  # the state went in as meant
        idx = bar.dofs[bar.free]
        fs = np.asarray(jfuncs["elastic"](fm, jnp.asarray(x)))[bar.free]
        fd = np.asarray(jfuncs["damping"](fm, jnp.asarray(x), jnp.asarray(v)))[bar.free]
        spring, damper = d.qfrc_spring[idx], d.qfrc_damper[idx]
        assert np.max(np.abs(spring)) > 1.0 and np.max(np.abs(damper)) > 0.1  # a real deformation/motion
        assert rel_err(fs, spring) <= FORCE_RTOL, rel_err(fs, spring)
        assert rel_err(fd, damper) <= FORCE_RTOL, rel_err(fd, damper)
        # Gravity: MuJoCo's bias force on a slide-joint vertex is its weight (minus sign convention).
        fg = np.asarray(jfuncs["gravity"](fm))[bar.free]
        np.testing.assert_allclose(fg, -d.qfrc_bias[idx], rtol=1e-12, atol=1e-15)


def test_forces_match_mujoco_full_scene(any_mesh, jfuncs):
    """On the scene MuJoCo steps (top layer on the hand), arm at home and at random nearby poses."""
    m, fm = any_mesh.mj_model, any_mesh.flex
    d = mujoco.MjData(m)
    dofs = mujoco_backend.vertex_dofs(any_mesh)
    free = dofs[:, 0] >= 0
    # Exactly the JAX free vertices have slide joints (the pinned and held ones have none).
    np.testing.assert_array_equal(np.flatnonzero(free), free_vertices(fm))
    rng = np.random.default_rng(1)
    home = np.asarray(robot.HOME_Q)
    for k in range(N_STATES):
        x, v = random_state(fm, rng)
        q = home if k < N_STATES // 2 else home + rng.normal(0.0, 0.03, 7)  # arm moves the held layer
        qpos, qvel = mujoco_backend.to_mujoco(any_mesh, x, v, q)
        d.qpos[:], d.qvel[:] = qpos, qvel
        mujoco.mj_forward(m, d)
        xm = mujoco_backend.vertex_positions(any_mesh, d)
        np.testing.assert_allclose(xm[free], x[free], atol=1e-12)
        if k < N_STATES // 2:  # at home the hand holds the top layer where it is at rest
            np.testing.assert_allclose(xm[fm.held], np.asarray(fm.x0)[fm.held], atol=1e-9)
        # JAX at MuJoCo's vertex positions (held layer where the hand put it; held/pinned velocity 0).
        fs = np.asarray(jfuncs["elastic"](fm, jnp.asarray(xm)))[free]
        fd = np.asarray(jfuncs["damping"](fm, jnp.asarray(xm), jnp.asarray(v)))[free]
        spring, damper = d.qfrc_spring[dofs[free]], d.qfrc_damper[dofs[free]]
        assert np.max(np.abs(spring)) > 1.0 and np.max(np.abs(damper)) > 0.1
        assert rel_err(fs, spring) <= FORCE_RTOL, (k, rel_err(fs, spring))
        assert rel_err(fd, damper) <= FORCE_RTOL, (k, rel_err(fd, damper))


def test_converged_bar_matches_mujoco():
    """The converged bar (13 x 13 x 193 nodes, 96,844 dofs; MuJoCo's scene compiled on demand within
    ``scene.FINE_ARENA_BYTES``, about 2.5 of the test's 4.5 minutes here): MuJoCo's spring, damper and gravity
    forces equal the JAX engine's at a deformed, moving state; the JAX equilibria with the TCP at home and 10 cm
    to the side (the bar carried along, as ``beam.settled_features``) leave every free vertex a MuJoCo net force
    below 1e-6 N, the bound of the default bar's statics test (tests/test_sim.py); and MuJoCo C settles the bar
    at home onto the JAX equilibrium."""
    model = scene.load(mesh="converged")
    fm, m = model.flex, model.mj_model
    assert m.nv == 3 * len(free_vertices(fm)) + len(model.arm.dof_adr)
    assert m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT
    d = mujoco.MjData(m)
    dofs = mujoco_backend.vertex_dofs(model)
    free = dofs[:, 0] >= 0
    np.testing.assert_array_equal(np.flatnonzero(free), free_vertices(fm))
    home = np.asarray(model.home_q)

    def forces(x, v, q):
        """MuJoCo's positions (nvert, 3) and spring, damper and bias forces on the free dofs (no solver)."""
        d.qpos[:], d.qvel[:] = mujoco_backend.to_mujoco(model, x, v, q, dofs)
        mujoco.mj_fwdPosition(m, d)
        mujoco.mj_fwdVelocity(m, d)
        idx = dofs[free]
        return mujoco_backend.vertex_positions(model, d), d.qfrc_spring[idx], d.qfrc_damper[idx], d.qfrc_bias[idx]

    x, v = random_state(fm, np.random.default_rng(3), dx=5e-4, dv=0.05)  # 0.5 mm: the layers are 5.4 mm apart
    xm, spring, damper, bias = forces(x, v, home)
    np.testing.assert_allclose(xm, x, atol=1e-9)
    assert np.max(np.abs(spring)) > 1.0 and np.max(np.abs(damper)) > 1e-3
    assert rel_err(np.asarray(flex.elastic_force(fm, jnp.asarray(x)))[free], spring) <= FORCE_RTOL
    assert rel_err(np.asarray(flex.damping_force(fm, jnp.asarray(x), jnp.asarray(v)))[free], damper) <= FORCE_RTOL
    np.testing.assert_allclose(np.asarray(flex.gravity_force(fm))[free], -bias, rtol=1e-12, atol=1e-15)

    tcp, rot = (np.asarray(a) for a in robot.tcp_pose(model.arm, model.home_q))
    side = robot.ik(model.arm, model.home_q, jnp.asarray(tcp + [0.0, 0.10, 0.0]), jnp.asarray(mat_to_quat(rot)))
    assert bool(side.ok)
    settle = jax.jit(lambda fm, x, held: statics.solve_static(fm, x, held, xtol=1e-9, max_iter=400))
    net, eq = {}, {}
    for name, q in (("home", home), ("10 cm sideways", np.asarray(side.q))):
        pose = tuple(np.asarray(a) for a in robot.tcp_pose(model.arm, jnp.asarray(q)))
        start = beam.carried(fm, fm.x0, (tcp, rot), pose)
        x, info = settle(fm, start, scene.held_positions(model, *map(jnp.asarray, pose)))
        assert bool(info.converged), name
        x = np.asarray(x)
        xm, spring, damper, bias = forces(x, np.zeros_like(x), q)
        np.testing.assert_allclose(xm, x, atol=1e-9, err_msg=name)  # the held layer where the hand holds it
        net[name] = float(np.max(np.abs(spring + damper - bias)))
        # The residual the JAX solver reports is this same net force.
        np.testing.assert_allclose(float(info.residual), net[name], rtol=1e-3, atol=1e-10, err_msg=name)
        # The criterion is sharp: the bar moved 1 micrometre off the equilibrium is far from it.
        off = x + np.where(free[:, None], np.random.default_rng(4).normal(0.0, 1e-6, x.shape), 0.0)
        _, spring_off, _, _ = forces(off, np.zeros_like(x), q)
        assert np.max(np.abs(spring_off - bias)) > 1e-3, name
        eq[name] = x
    assert np.max(eq["10 cm sideways"][:, 1] - np.asarray(fm.x0)[:, 1]) > 0.09  # it bent the bar sideways
    assert all(f < 1e-6 for f in net.values()), f"MuJoCo net force (N) at the JAX equilibria: {net}"

    # MuJoCo C stepping the bar at h = 2 s (the speed benchmarks' timestep) from its rest shape, set moving down at
    # 1 mm/s (a bar at rest is "still" for the settle criterion), settles onto the JAX equilibrium. Its
    # conjugate-gradient solver, whose arrays fit the 1 GB arena whatever constraints are active (Newton's do not).
    # Settled as the default bar's reference is (tests/test_sim.py: below 1e-6 m/s), its feature points agree
    # within that test's 1 mm, and every vertex within 0.1 micrometre.
    ref = sim.MujocoBackend(model, timestep=2.0, settle_tol=1e-6, max_settle_steps=20, solver="cg")
    v = np.where(free[:, None], [0.0, 0.0, -1e-3], 0.0)
    st = ref.settle(mujoco_backend.MjState(*mujoco_backend.to_mujoco(model, np.asarray(fm.x0), v, home, dofs)))
    assert st.settled and st.steps > 0, st.steps
    x_mj = ref.positions(st)
    features = np.asarray(scene.feature_points(model, jnp.asarray(eq["home"])))
    assert np.max(np.linalg.norm(ref.features(st) - features, axis=-1)) < 1e-3
    assert np.max(np.abs(x_mj - eq["home"])) < 1e-7


# --------------------------------------------------------------------------- energy


def test_energy_gradient_is_minus_force(any_mesh, jfuncs):
    fm = any_mesh.flex
    rng = np.random.default_rng(2)
    for _ in range(4):
        x = jnp.asarray(random_state(fm, rng)[0])
        grad = jfuncs["grad"](fm, x)
        force = jfuncs["elastic"](fm, x) + jfuncs["gravity"](fm)
        assert rel_err(grad, -force) <= 1e-9, rel_err(grad, -force)


def test_energy_finite_differences(model, jfuncs):
    fm = model.flex
    rng = np.random.default_rng(3)
    for _ in range(4):
        x, _ = random_state(fm, rng)
        direction = rng.normal(size=x.shape)
        direction /= np.max(np.abs(direction))  # up to 1 m per unit step
        slope = float(np.sum(np.asarray(jfuncs["grad"](fm, jnp.asarray(x))) * direction))
        eps = 1e-6
        e_plus = float(jfuncs["energy"](fm, jnp.asarray(x + eps * direction)))
        e_minus = float(jfuncs["energy"](fm, jnp.asarray(x - eps * direction)))
        fd = (e_plus - e_minus) / (2 * eps)
        assert abs(slope) > 1e-2
        assert abs(fd - slope) <= 1e-8 * abs(slope), (fd, slope)


def test_pair_edge_energy_equals_tet_by_tet(model):
    """The energy over each layer pair's distinct edges (summed stiffness C) equals the tets' own
    1/4 s_t^T K_t s_t summed tet by tet (numpy, from the per-tet data read off MuJoCo's model)."""
    fm = model.flex
    rng = np.random.default_rng(11)
    tets, k, rest = np.asarray(fm.tets), np.asarray(fm.stiffness), np.asarray(fm.rest_sq)
    for _ in range(3):
        x, _ = random_state(fm, rng, dx=0.02)
        g = x[tets[:, flex.TET_EDGES[:, 0]]] - x[tets[:, flex.TET_EDGES[:, 1]]]
        s = np.sum(g * g, axis=-1) - rest
        weight = np.asarray(fm.mass)[:, None] * np.asarray(fm.gravity)
        ref = 0.25 * np.einsum("te,tef,tf->", s, k, s) - np.sum(weight * x)
        got = float(flex.energy(fm, jnp.asarray(x)))
        assert abs(got - ref) <= 1e-12 * abs(ref), (got, ref)


def test_line_energy_is_the_energy_along_the_line(any_mesh):
    fm = any_mesh.flex
    rng = np.random.default_rng(12)
    x, _ = random_state(fm, rng, dx=0.02)
    dx = np.zeros_like(x)
    dx[fm.free] = rng.normal(0.0, 0.01, dx[fm.free].shape)
    x, dx = jnp.asarray(x), jnp.asarray(dx)
    e0, c = flex.line_energy(fm, x, *flex.edge_tensions(fm, x), dx)
    assert abs(float(e0) - float(flex.energy(fm, x))) <= 1e-12 * abs(float(e0))
    for a in (0.3, 1.0, 3.0):
        quartic = a * (c[0] + a * (c[1] + a * (c[2] + a * c[3])))
        diff = flex.energy(fm, x + a * dx) - flex.energy(fm, x)
        assert abs(float(quartic - diff)) <= 1e-9 * abs(float(diff)), (a, float(quartic), float(diff))


def _energy_along(fm, x, dx, alphas) -> np.ndarray:
    """flex.energy(x + a dx) for each a: the independent reference for the line search."""
    energy = jax.jit(jax.vmap(lambda a: flex.energy(fm, x + a * dx)))
    return np.asarray(energy(jnp.asarray(alphas)))


def _soft_factor_direction(fm, rng, softness: float):
    """A random deformed state x, and a descent direction dx = (softness * H_mj + I)^-1 f(x) from a factor of
    MuJoCo's (positive semi-definite) H scaled by ``softness``: a chord step whose factor is too soft or too
    stiff, whose energy minimum along the line is not at 1."""
    x, _ = random_state(fm, rng, dx=0.01)
    x = jnp.asarray(x)
    diag, upper = flex.hessian_blocks(fm, x)
    factor = flex.block_cholesky(softness * diag + jnp.eye(fm.block), softness * upper)
    f = (flex.elastic_force(fm, x) + flex.gravity_force(fm))[fm.free]
    step = flex.block_solve(factor, f.reshape(fm.n_free_layers, fm.block)).reshape(-1, 3)
    return x, factor, jnp.zeros_like(x).at[fm.free].set(step)


@pytest.mark.parametrize("softness", [0.5, 1.0])
def test_line_minimiser_is_the_energy_minimum_along_the_line(model, softness):
    """statics.line_minimiser, from the quartic's coefficients, against flex.energy on a fine grid of lengths."""
    fm = model.flex
    x, _, dx = _soft_factor_direction(fm, np.random.default_rng(3), softness)
    _, c = flex.line_energy(fm, x, *flex.edge_tensions(fm, x), dx)
    grid = np.linspace(1 / 16, 2.0, 3001)
    e = _energy_along(fm, x, dx, grid)
    ref = grid[np.argmin(e)]
    assert 1 / 16 < ref < 2.0, ref  # an interior minimum, away from 1
    assert abs(ref - 1.0) > 0.05, ref
    got = float(statics.line_minimiser(c, 1 / 16, 2.0))
    assert abs(got - ref) <= grid[1] - grid[0], (got, ref)
    # clipped to the interval when the minimum lies beyond it
    lo, hi = (1 / 16, 0.5 * ref) if ref > 1 else (1.5 * ref, 2.0)
    assert float(statics.line_minimiser(c, lo, hi)) == pytest.approx(hi if ref > 1 else lo)


def test_unshifted_step_goes_to_the_energy_minimum_along_it(model):
    """newton_move with a factor too stiff (1.3 x MuJoCo's H): the step is scaled to the energy's minimum along
    it (about 1.7x), so it lowers the energy as far as the best length on a fine grid does."""
    fm = model.flex
    x, factor, dx = _soft_factor_direction(fm, np.random.default_rng(4), 1.3)
    assert 2.0 * float(jnp.max(jnp.abs(dx))) < statics.MAX_STEP  # no cap on the lengths tried
    x_new, step, _, failed = statics.newton_move(fm, factor, x, jnp.zeros(()))
    assert not bool(failed)
    grid = np.linspace(1 / 16, 2.0, 3001)
    e = _energy_along(fm, x, dx, grid)
    scale = float(step) / float(jnp.max(jnp.abs(dx)))
    assert abs(scale - grid[np.argmin(e)]) <= grid[1] - grid[0], (scale, grid[np.argmin(e)])
    e_new = float(flex.energy(fm, x_new))
    assert e_new <= e.min() + 1e-9 * abs(e.min()), (e_new, e.min(), float(flex.energy(fm, x)))


def test_pair_topology_rejects_irregular_grids(model):
    fm = model.flex
    tets, k, rest = np.asarray(fm.tets), np.asarray(fm.stiffness), np.asarray(fm.rest_sq)
    with pytest.raises(ValueError, match="adjacent"):
        bad = tets.copy()
        bad[0, 0] += 2 * fm.n_per  # a tet spanning three layers
        flex.pair_topology(bad, k, rest, fm.n_layers, fm.n_per)
    with pytest.raises(ValueError, match="rest length"):
        r = rest.copy()
        r[0] *= 1.01  # all six edges of one tet: some are shared with its neighbours
        flex.pair_topology(tets, k, r, fm.n_layers, fm.n_per)
    with pytest.raises(ValueError, match="same number"):
        flex.pair_topology(tets[:-1], k[:-1], rest[:-1], fm.n_layers, fm.n_per)
    with pytest.raises(ValueError, match="positive semi-definite"):
        flex.pair_topology(tets, -k, rest, fm.n_layers, fm.n_per)  # a stiffness no square root exists for
    with pytest.raises(ValueError, match="adjacent"):  # a tet-by-tet mesh needs its tets layered too
        flex.check_layered(bad, fm.n_per)


def test_finely_meshed_scene_loads_from_the_pinned_bar(model, monkeypatch):
    """Above ``PAIR_MAX_PER`` vertices per layer, ``sim.load`` reads the bar off a compile with every vertex
    pinned and compiles MuJoCo's scene only when asked for: forced on the paper's mesh, it gives the same bar,
    masses, arm (its joints' addresses in the scene included) and MuJoCo model as the direct route."""
    monkeypatch.setattr(flex, "PAIR_MAX_PER", 3)
    fine = scene.load()
    assert fine.flex.tetwise and fine.compiled._model is None
    for k in ("x0", "tets", "stiffness", "rest_sq", "mass"):
        np.testing.assert_array_equal(np.asarray(getattr(fine.flex, k)), np.asarray(getattr(model.flex, k)), k)
    assert (fine.arm.qpos_adr, fine.arm.dof_adr) == (model.arm.qpos_adr, model.arm.dof_adr)
    np.testing.assert_array_equal(np.asarray(fine.held_local), np.asarray(model.held_local))
    a, b = fine.mj_model, model.mj_model
    assert a.nv == b.nv and fine.scene_hash == model.scene_hash
    for k in ("qpos0", "body_pos", "body_mass", "flex_vert", "flex_vertbodyid", "flex_stiffness", "flexedge_length0"):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k), k)


def test_tetwise_engine_equals_layer_pairs(model):
    """The same bar worked tet by tet (its layer-pair fields dropped) gives the layer-pair engine's forces,
    Hessian blocks, line energy, dynamics step and static equilibrium to round-off."""
    fm = model.flex
    empty = jnp.zeros((0,))
    tw = fm.replace(pair_edges=(), tet_edges=(), pair_stiffness=empty, pair_rest_sq=empty, pair_root=empty)
    assert tw.tetwise and not fm.tetwise
    rng = np.random.default_rng(13)
    x, v = (jnp.asarray(a) for a in random_state(fm, rng, dx=0.02))
    for f in (flex.elastic_force, flex.energy):
        assert rel_err(f(tw, x), f(fm, x)) <= 1e-13
    assert rel_err(flex.damping_force(tw, x, v), flex.damping_force(fm, x, v)) <= 1e-13
    for compressive in (0.0, 0.5, 1.0):
        for a, b in zip(flex.hessian_blocks(tw, x, compressive), flex.hessian_blocks(fm, x, compressive),
                        strict=True):
            assert rel_err(a, b) <= 1e-13
    dx = v * 0.01
    assert rel_err(flex.line_energy(tw, x, *flex.edge_tensions(tw, x), dx)[1],
                   flex.line_energy(fm, x, *flex.edge_tensions(fm, x), dx)[1]) <= 1e-13
    held = fm.x0[fm.held] + jnp.array([0.05, 0.0, -0.03])
    assert rel_err(flex.step(tw, x, v, held)[0], flex.step(fm, x, v, held)[0]) <= 1e-13
    a, b = statics.solve_static(tw, fm.x0, held)[0], statics.solve_static(fm, fm.x0, held)[0]
    assert float(jnp.max(jnp.abs(a - b))) <= 1e-12


def test_pair_root_squares_to_the_summed_stiffness(model):
    """H's Gauss-Newton factor: R^T R = C for each layer pair, and pair_root holds sqrt(2) R sigma at each
    vertex's edges (so that Z^T Z = 2 G^T C G, checked against autodiff in the Hessian tests below)."""
    fm = model.flex
    c = np.asarray(fm.pair_stiffness)
    r = flex._square_root(c)
    np.testing.assert_allclose(np.swapaxes(r, -1, -2) @ r, c, rtol=0, atol=1e-12 * np.abs(c).max())
    # In pair_root's layout (an edge slot m at each vertex a): the root's columns at two slots multiply to
    # 2 C between their edges, times the edges' signs at the two vertices (zero at padding slots).
    st = flex._static(fm)
    gram = np.einsum("pkam,pkbn->pambn", np.asarray(fm.pair_root), np.asarray(fm.pair_root))
    c_pad = np.pad(c, ((0, 0), (0, 1), (0, 1)))  # edge ne: the padding slots' edge
    ids, sign = st["vert_edges"], st["vert_sign"]
    want = 2.0 * c_pad[:, ids[:, :, None, None], ids[None, None]] * sign[:, :, None, None] * sign[None, None]
    np.testing.assert_allclose(gram, want, rtol=0, atol=1e-12 * np.abs(c).max())


# --------------------------------------------------------------------------- the matrix H


def dense_from_blocks(diag, upper) -> np.ndarray:
    diag, upper = np.asarray(diag), np.asarray(upper)
    n, b = diag.shape[0], diag.shape[1]
    a = np.zeros((n * b, n * b))
    for k in range(n):
        a[k * b:(k + 1) * b, k * b:(k + 1) * b] = diag[k]
    for k in range(n - 1):
        a[k * b:(k + 1) * b, (k + 1) * b:(k + 2) * b] = upper[k]
        a[(k + 1) * b:(k + 2) * b, k * b:(k + 1) * b] = upper[k].T
    return a


@pytest.fixture(scope="module")
def deformed_states(any_mesh):
    rng = np.random.default_rng(4)
    return [random_state(any_mesh.flex, rng)[0] for _ in range(3)]


def test_hessian_matvec_equals_blocks(any_mesh, jfuncs, deformed_states):
    fm = any_mesh.flex
    rng = np.random.default_rng(5)
    for x in deformed_states:
        dense = dense_from_blocks(*jfuncs["blocks"](fm, jnp.asarray(x), 0.0))
        np.testing.assert_allclose(dense, dense.T, rtol=0, atol=1e-9 * np.abs(dense).max())
        u = np.zeros_like(x)
        moving = free_vertices(fm)
        u[moving] = rng.normal(size=u[moving].shape)
        hu = np.asarray(jfuncs["matvec"](fm, jnp.asarray(x), jnp.asarray(u)))[fm.free].reshape(-1)
        k = free_dofs(fm)
        ref = dense[np.ix_(k, k)] @ u[fm.free].reshape(-1)[k]
        assert rel_err(hu[k], ref) <= 1e-10, rel_err(hu[k], ref)
        # The matvec over all vertices is the product with a symmetric matrix: <a, H b> = <b, H a>.
        a, b = rng.normal(size=x.shape), rng.normal(size=x.shape)
        ahb = np.sum(a * np.asarray(jfuncs["matvec"](fm, jnp.asarray(x), jnp.asarray(b))))
        bha = np.sum(b * np.asarray(jfuncs["matvec"](fm, jnp.asarray(x), jnp.asarray(a))))
        assert abs(ahb - bha) <= 1e-10 * abs(ahb)


def test_exact_hessian_blocks_equal_autodiff(any_mesh, jfuncs, deformed_states):
    fm = any_mesh.flex
    nv = fm.x0.shape[0]
    dofs = (free_vertices(fm)[:, None] * 3 + np.arange(3)).reshape(-1)
    k = free_dofs(fm)
    for x in deformed_states:
        exact = dense_from_blocks(*jfuncs["blocks"](fm, jnp.asarray(x), 1.0))
        ad = np.asarray(jfuncs["hessian"](fm, jnp.asarray(x))).reshape(3 * nv, 3 * nv)[np.ix_(dofs, dofs)]
        assert rel_err(exact[np.ix_(k, k)], ad) <= 1e-8, rel_err(exact[np.ix_(k, k)], ad)
        # The held vertices' rows and columns in the blocks (FlexModel.masked) are the identity's.
        held = np.setdiff1d(np.arange(len(exact)), k)
        np.testing.assert_array_equal(exact[held], np.eye(len(exact))[held])
        # The state has compressed edges, so MuJoCo's H (tensile geometric term only) differs from it.
        mj_h = dense_from_blocks(*jfuncs["blocks"](fm, jnp.asarray(x), 0.0))[np.ix_(k, k)]
        assert rel_err(mj_h, ad) > 1e-4


def test_mujoco_hessian_is_positive_semidefinite(any_mesh, jfuncs, deformed_states):
    fm = any_mesh.flex
    for x in [*deformed_states, random_state(fm, np.random.default_rng(6), dx=0.03)[0]]:
        dense = dense_from_blocks(*jfuncs["blocks"](fm, jnp.asarray(x), 0.0))
        eig = np.linalg.eigvalsh(0.5 * (dense + dense.T))
        assert eig.min() >= -1e-9 * eig.max(), (eig.min(), eig.max())


# --------------------------------------------------------------------------- block-tridiagonal solve


@pytest.mark.parametrize("n, b", [(15, 12), (2, 5), (6, 1), (4, flex.UNROLL_MAX_BLOCK + 12)])
def test_block_solve_matches_dense(n, b):
    rng = np.random.default_rng(7 + n)
    # A = L L^T with L block lower-bidiagonal: symmetric positive definite and block-tridiagonal.
    low = np.zeros((n * b, n * b))
    for k in range(n):
        low[k * b:(k + 1) * b, k * b:(k + 1) * b] = np.tril(rng.normal(0, 0.3, (b, b)), -1) + np.diag(
            rng.uniform(1.0, 3.0, b))
        if k:
            low[k * b:(k + 1) * b, (k - 1) * b:k * b] = rng.normal(0, 0.5, (b, b))
    a = low @ low.T
    diag = np.stack([a[k * b:(k + 1) * b, k * b:(k + 1) * b] for k in range(n)])
    upper = np.stack([a[k * b:(k + 1) * b, (k + 1) * b:(k + 2) * b] for k in range(n - 1)])
    np.testing.assert_array_equal(dense_from_blocks(diag, upper), a)  # nothing outside the band
    factor = jax.jit(flex.block_cholesky)(jnp.asarray(diag), jnp.asarray(upper))
    for _ in range(3):
        r = rng.normal(size=(n, b))
        z = np.asarray(jax.jit(flex.block_solve)(factor, jnp.asarray(r)))
        ref = np.linalg.solve(a, r.reshape(-1)).reshape(n, b)
        assert rel_err(z, ref) <= 1e-10, rel_err(z, ref)


def test_block_solve_physical_matrix(any_mesh, jfuncs, deformed_states):
    """The system the discrete step solves, M + (h^2 + h beta) H: the residual of the solve is tiny."""
    fm = any_mesh.flex
    c = float(fm.timestep**2 + fm.timestep * fm.damping)
    diag, upper = jfuncs["blocks"](fm, jnp.asarray(deformed_states[0]), 0.0)
    m_free = np.repeat(np.asarray(fm.mass)[fm.free], 3).reshape(fm.n_free_layers, fm.block)
    diag = c * np.asarray(diag) + np.stack([np.diag(mf) for mf in m_free])
    upper = c * np.asarray(upper)
    a = dense_from_blocks(diag, upper)
    r = np.random.default_rng(8).normal(size=(fm.n_free_layers, fm.block))
    z = np.asarray(flex.block_solve(flex.block_cholesky(jnp.asarray(diag), jnp.asarray(upper)), jnp.asarray(r)))
    ref = np.linalg.solve(a, r.reshape(-1))
    assert np.linalg.norm(a @ z.reshape(-1) - r.reshape(-1)) <= 1e-12 * np.linalg.norm(r)
    assert rel_err(z.reshape(-1), ref) <= 1e-8, rel_err(z.reshape(-1), ref)


# --------------------------------------------------------------------------- dynamics


def test_trajectory_matches_mujoco_both_ends_held(bar, jfuncs):
    """500 steps (h = 5 ms) of flex.step equal MuJoCo's mj_step from a deformed, moving state."""
    fm = bar.fm
    assert bar.m.opt.timestep == float(fm.timestep) == 0.005
    rng = np.random.default_rng(9)
    d = mujoco.MjData(bar.m)
    x, v = random_state(fm, rng)
    bar.set_state(d, x, v)
    held = jnp.asarray(x[fm.held])
    xj, vj = jnp.asarray(bar.positions(d)), jnp.asarray(v)
    err_x = err_v = motion = 0.0
    for _ in range(500):
        mujoco.mj_step(bar.m, d)
        xj, vj = jfuncs["step"](fm, xj, vj, held)
        xm, vm = bar.positions(d), bar.velocities(d)
        err_x = max(err_x, float(np.max(np.abs(xm - np.asarray(xj)))))
        err_v = max(err_v, float(np.max(np.abs(vm - np.asarray(vj)))))
        motion = max(motion, float(np.max(np.abs(xm - x))))
    assert mj_warnings(d) == 0, [w.number for w in d.warning]
    assert motion > 0.01  # the bar really moved (it swings and sags under gravity)
    assert err_x <= 1e-8, err_x
    assert err_v <= 1e-7, err_v
    assert np.all(np.isfinite(np.asarray(xj)))


@pytest.mark.parametrize("variant", ["paper", "authors"])
def test_trajectory_with_moving_gripper_matches_mujoco(model, variant):
    """Full scene: the arm follows a joint path (200 steps) then holds still (100 steps); on the default scene
    and on the authors' mesh and attachment."""
    if variant == "authors":
        model = scene.load(mesh="authors", attachment="authors")
    h = float(model.flex.timestep)
    ref = mujoco_backend.MujocoBackend(model, timestep=h)
    m = ref.m
    home = np.asarray(model.home_q)
    p0, r0 = robot.tcp_pose(model.arm, model.home_q)
    target = np.asarray(p0) + np.array([0.03, -0.04, -0.05])
    quat = mat_to_quat(r0 @ rot_x(0.2) @ rot_y(-0.15))
    res = robot.ik(model.arm, model.home_q, jnp.asarray(target), quat)
    assert bool(res.ok)
    q1 = np.asarray(res.q)
    n_move, n_hold = 200, 100
    s = np.concatenate([0.5 - 0.5 * np.cos(np.pi * np.arange(n_move + 1) / n_move), np.ones(n_hold)])
    qs = home + s[:, None] * (q1 - home)

    d = mujoco.MjData(m)
    st0 = ref.init()
    d.qpos[:], d.qvel[:] = st0.qpos, st0.qvel
    arm_q, arm_v = list(model.arm.qpos_adr), list(model.arm.dof_adr)
    state = sim.init(model)
    step = jax.jit(lambda st, q: sim.step(model, st, q))
    err, motion = 0.0, 0.0
    x0 = np.asarray(model.flex.x0)
    for k in range(len(qs) - 1):
        d.qpos[arm_q], d.qvel[arm_v] = qs[k], (qs[k + 1] - qs[k]) / h
        mujoco.mj_step(m, d)
        d.qpos[arm_q], d.qvel[arm_v] = qs[k + 1], 0.0
        state = step(state, jnp.asarray(qs[k + 1]))
        xm = mujoco_backend.vertex_positions(model, d)
        err = max(err, float(np.max(np.abs(xm - np.asarray(state.x)))))
        motion = max(motion, float(np.max(np.abs(xm - x0))))
    assert mj_warnings(d) == 0, [w.number for w in d.warning]
    assert motion > 0.03
    # The held layer: JAX puts it where the hand is at q_{k+1}.
    xm = mujoco_backend.vertex_positions(model, d)
    np.testing.assert_allclose(np.asarray(state.x)[model.flex.held], xm[model.flex.held], atol=1e-9)
    # Issue requirement: within 1 mm. The only modelling difference is the held layer's velocity during a
    # step (JAX: the chord (x_{k+1} - x_k) / h; MuJoCo: the hand's velocity J(q_k) qdot at the start of the
    # step), a few micrometres here; 0.1 mm still leaves a wide margin.
    assert err <= 1e-4, f"max vertex distance JAX vs MuJoCo over the trajectory: {err:.3e} m (asserted 0.1 mm)"
