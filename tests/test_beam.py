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


def test_the_papers_mesh_locks_in_bending(coarse):
    """One linear tetrahedron across: the paper's resolution is 5-6x too stiff sideways and buckles at about
    4x Euler's load, after about 3.3 cm of push (the figures the README states)."""
    ratio = coarse["k"]["lateral"] / coarse["theory"].lateral
    assert 5.0 < ratio < 6.2, ratio
    onset = beam.buckling_onset(coarse["model"], step=2e-3)
    assert 3.5 < onset["load"] / coarse["theory"].euler_load < 4.5, onset
    assert 0.030 < onset["drop"] < 0.036, onset


def test_refining_the_mesh_converges_to_beam_theory(coarse):
    """Halving the elements (3 x 3 x 33 nodes) cuts the lateral stiffness's excess over 12 E I / L^3 about
    4-fold (second order in the element size)."""
    fine = scene.load(section_nodes=3, layers=33)
    k_c, k_f = coarse["k"]["lateral"], beam.stiffness(fine)["lateral"]
    exact = beam.theory(fine).lateral
    assert k_f > exact and 3.0 < (k_c - exact) / (k_f - exact) < 5.0
