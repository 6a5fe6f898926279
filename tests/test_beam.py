"""The bar against beam theory (:mod:`mjx_dlo.sim.beam`): closed forms of the clamped-guided bar, not MuJoCo on the
same mesh."""

from __future__ import annotations

import numpy as np
import pytest

from mjx_dlo.sim import beam, scene


@pytest.fixture(scope="module")
def coarse(model):
    return {"model": model, "theory": beam.theory(model), "k": beam.stiffness(model)}


def test_closed_forms_of_the_papers_bar(coarse):
    th = coarse["theory"]
    assert th.length == pytest.approx(1.03)
    assert th.euler_load == pytest.approx(4 * np.pi**2 * 2.5e6 * 0.05**4 / 12 / 1.03**2)  # about 48 N
    assert 1e3 * th.euler_drop == pytest.approx(8.0, abs=0.05)


def test_axial_stiffness_is_EA_over_L(coarse):
    """Pushing the top straight down: E A / L within 2 % (the Poisson effect of the held layers adds ~1 %)."""
    assert coarse["k"]["axial"] / coarse["theory"].axial == pytest.approx(1.0, abs=0.02)


def test_stiffness_and_push_hessian_are_derivatives_of_settled_bars(coarse):
    """The tangent stiffness at rest (:func:`beam.stiffness`) and the Hessian's derivative per metre of push (the G
    of :func:`beam.linear_buckling`) against central differences over bars settled with the top layer moved by
    +-h: they agree, and the differences shrink 4-fold as h halves (the differences' own second-order error)."""
    model = coarse["model"]
    fm = beam._weightless(model)
    held = fm.x0[fm.held]
    rest = beam._at_rest(fm)

    def settled(axis, move):
        return beam._solve(fm, fm.x0, held.at[:, axis].add(move))

    for name, axis in (("axial", 2), ("lateral", 0)):
        errors = []
        for h in (1e-3, 5e-4):
            f = [float(beam._grip(fm, settled(axis, s * h))[axis]) for s in (1.0, -1.0)]
            errors.append(abs((f[0] - f[1]) / (2 * h) / coarse["k"][name] - 1.0))
        assert errors[1] < 2e-5 and 3.5 < errors[0] / errors[1] < 4.5, (name, errors)
    errors = []
    for h in (1e-3, 5e-4):
        pushed, pulled = beam._blocks(fm, settled(2, -h)), beam._blocks(fm, settled(2, h))
        errors.append(max(float(np.max(np.abs((a - b) / (2 * h) - g)) / np.max(np.abs(g)))
                          for a, b, g in zip(pushed, pulled, rest["g"], strict=True)))
    assert errors[1] < 2e-6 and 3.5 < errors[0] / errors[1] < 4.5, errors


def test_the_papers_mesh_locks_in_bending(coarse):
    """One linear tetrahedron across: the paper's resolution is 5-6x too stiff sideways and buckles at about
    4x Euler's load, after about 3.3 cm of push (the figures the README states)."""
    ratio = coarse["k"]["lateral"] / coarse["theory"].lateral
    assert 5.0 < ratio < 6.2, ratio
    onset = beam.buckling_onset(coarse["model"], step=2e-3)
    assert 3.5 < onset["load"] / coarse["theory"].euler_load < 4.5, onset
    assert 0.030 < onset["drop"] < 0.036, onset
    # the linearised onset (no path followed) agrees with the path's instability on this symmetric mesh
    linear = beam.linear_buckling(coarse["model"])
    assert linear["drop"] == pytest.approx(onset["drop"], rel=0.05), (linear, onset)
    assert linear["load"] == pytest.approx(onset["load"], rel=0.05), (linear, onset)


def test_refining_the_mesh_converges_to_beam_theory(coarse):
    """Halving the elements (3 x 3 x 33 nodes) cuts the excess over beam theory about 4-fold (second order in
    the element size), of the lateral stiffness over 12 E I / L^3 and of the linearised buckling load over
    Euler's; the onset comes after about 1.4 cm of push instead of 3.2 cm."""
    fine = scene.load(mesh="3x33")
    th = beam.theory(fine)
    k_c, k_f = coarse["k"]["lateral"], beam.stiffness(fine)["lateral"]
    assert k_f > th.lateral and 3.0 < (k_c - th.lateral) / (k_f - th.lateral) < 5.0
    p_c = beam.linear_buckling(coarse["model"])["load"] / th.euler_load - 1.0
    onset = beam.linear_buckling(fine)
    p_f = onset["load"] / th.euler_load - 1.0
    assert p_f > 0.0 and 3.0 < p_c / p_f < 5.0, (p_c, p_f)
    assert 0.013 < onset["drop"] < 0.016, onset


def test_mesh_names():
    """``sim.load(mesh=...)``: the named meshes and NxL, with the layer spacing following the bar's length."""
    grid = {"end_centres": False}
    assert scene.mesh_overrides("paper") == {"section_nodes": 2, "layers": 17, **grid}
    assert scene.mesh_overrides("fine") == {"section_nodes": 4, "layers": 65, **grid}
    assert scene.mesh_overrides("converged") == {"section_nodes": 13, "layers": 193, **grid}
    assert scene.mesh_overrides("FINE", length=0.515) == {"section_nodes": 4, "layers": 33, **grid}
    assert scene.mesh_overrides("3x33") == {"section_nodes": 3, "layers": 33, **grid}
    assert scene.mesh_overrides("authors") == {"section_nodes": 2, "layers": 17, "end_centres": True}
    for bad in ("coarse", "3x", "axb"):
        with pytest.raises(ValueError, match="unknown mesh"):
            scene.mesh_overrides(bad)
    with pytest.raises(ValueError, match="not both"):
        scene.load(mesh="fine", layers=17)
    with pytest.raises(ValueError, match="section_nodes"):
        scene.load(mesh="17x17")


def test_the_converged_bar_bends_and_buckles_as_beam_theory_says():
    """``sim.load(mesh="converged")`` (13 x 13 x 193 nodes, 32,617 vertices, worked tet by tet): its lateral
    stiffness within 5 % of 12 E I / L^3 (still above it: linear tetrahedra converge from the stiff side), its
    linearised buckling load and onset within 10 % of Euler's, and its axial stiffness E A / L within 1 %. The
    onset is bisected to 0.1 mm (1 % of Euler's)."""
    model = scene.load(mesh="converged")
    assert model.flex.tetwise and model.flex.x0.shape[0] == 169 * 193
    th = beam.theory(model)
    row = beam.measure(model, limit=0.02, tol=1e-4)
    assert 1.0 < row["lateral / 12EI/L^3"] < 1.05, row
    assert row["axial / EA/L"] == pytest.approx(1.0, abs=0.01), row
    assert row["onset load / Euler"] == pytest.approx(1.0, abs=0.10), row
    assert row["onset drop mm"] / (1e3 * th.euler_drop) == pytest.approx(1.0, abs=0.10), row


def test_the_converged_bar_takes_the_authors_grasp():
    """An odd number of nodes across gives the converged bar a top centre node, so ``attachment="authors"`` holds
    it as on the authors' mesh: the top centre node and the two +x top corners, the rest of the top layer free."""
    model = scene.load(mesh="converged", attachment="authors")
    fm = model.flex
    held = np.asarray(fm.x0)[list(fm.held_ids)]
    axis = np.array([*scene.BAR_AXIS_XY, scene.BAR_TOP_Z])
    np.testing.assert_allclose(held - axis, [[0.0, 0.0, 0.0], [0.025, -0.025, 0.0], [0.025, 0.025, 0.0]], atol=1e-9)
    assert fm.masked and fm.tetwise and len(fm.pinned_ids) == 169
    assert model.scene_hash != scene.load(mesh="converged").scene_hash


def test_settled_features_at_the_bending_poses(coarse):
    """The bending poses of ``beam.POSES`` have one equilibrium: reached in one static solve or in three
    increments, the feature points agree to a micron; the 10 cm moves carry the top feature point along with
    the gripper (the 0.5 rad turns shift it less)."""
    model = coarse["model"]
    one = beam.settled_features(model)
    three = beam.settled_features(model, increments=3)
    assert one.shape == (len(beam.POSES), 4, 3)
    np.testing.assert_allclose(one, three, atol=1e-6)
    home = np.asarray(scene.feature_points(model, model.flex.x0))
    assert 0.08 < one[0, 3, 0] - home[3, 0] < 0.10 and abs(one[0, 3, 1] - home[3, 1]) < 1e-3
    assert 0.08 < one[1, 3, 1] - home[3, 1] < 0.10 and abs(one[1, 3, 0] - home[3, 0]) < 1e-3


def test_settled_features_follow_the_clamped_guided_beam_on_a_thin_layered_mesh():
    """On 4 x 4 x 129 nodes (8 mm layers), settling the bar after a 10 cm sideways move of the TCP from the rest
    shape with only the held layer moved folds the top elements into an equilibrium of 9x the energy, 2 cm
    off; ``settled_features`` (the bar carried along with the gripper first) gives the clamped-guided beam's
    cubic, x = 10 cm (3 s^2 - 2 s^3) at height fraction s, within 3 mm (gravity)."""
    import jax.numpy as jnp

    from mjx_dlo.sim import flex, robot

    model = scene.load(mesh="4x129")
    fm = model.flex
    f = beam.settled_features(model, poses=(beam.POSES[0],))[0]
    s = (f[:, 2] - float(fm.x0[0, 2])) / model.params.length
    cubic = scene.BAR_AXIS_XY[0] + model.params.width / 2 + scene.MARKER_OFFSET + 0.1 * (3 * s**2 - 2 * s**3)
    assert np.max(np.abs(f[:, 0] - cubic)) < 3e-3, (f[:, 0], cubic)
    tcp, rot = (np.asarray(a) for a in robot.tcp_pose(model.arm, model.home_q))
    held = scene.held_positions(model, jnp.asarray(tcp + np.array([0.1, 0.0, 0.0])), jnp.asarray(rot))
    folded, ok = beam._settle(fm, fm.x0, held)
    carried, ok2 = beam._settle(fm, beam.carried(fm, fm.x0, (tcp, rot), (tcp + np.array([0.1, 0.0, 0.0]), rot)), held)
    assert bool(ok) and bool(ok2)
    assert float(flex.energy(fm, folded)) > 5 * float(flex.energy(fm, carried))
    assert np.max(np.abs(np.asarray(scene.feature_points(model, folded))[:, 0] - cubic)) > 0.01


def test_ladder_table_rows_and_markdown():
    rows = beam.ladder_table(["2x17", "3x9"], onset=False, features=True)
    assert [r["mesh"] for r in rows] == ["2x2x17", "3x3x9"]
    key = "features vs 3x3x9 mm"
    assert rows[1][key] == 0.0 and rows[0][key] > 0.0
    table = beam.markdown(rows).splitlines()
    assert table[0].startswith("| mesh | vertices |") and key in table[0] and len(table) == 4


def test_drop_table_bows_the_authors_grasp_toward_minus_x():
    """``python -m mjx_dlo.sim.beam --drop``: per mesh, the top-layer grasp and the authors' (REFERENCE.md: their
    bar bows toward -x, by 3, 11 and 48 mm at 1, 2 and 3 cm drops); the paper's grid has no top centre node."""
    rows = beam.drop_table(["paper", "authors"])
    assert [(r["mesh"], r["attachment"]) for r in rows] == [
        ("2x2x17", "top"), ("2x2x17 + end centres", "top"), ("2x2x17 + end centres", "authors")]
    bows = np.array([[r[f"x at {d} mm drop, mm"] for d in (10, 20, 30)] for r in rows])
    assert np.all(np.abs(bows[:2]) < 2.0), bows
    assert np.all(np.diff(bows[2]) < 0) and bows[2, 2] < -10.0, bows
