"""Material identification (mjx_dlo.identify) on shapes made by the forward simulator of a bar compiled by MuJoCo
with the true material: recovery from the default material, what shapes alone can and cannot tell, bad input."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_dlo import identify, sim

pytestmark = pytest.mark.usefixtures("compile_cache")

#: The bar to identify: the paper's M5 foam (0.59 MPa) and a mass other than the default 0.2 kg.
TRUE = {"young": 0.59e6, "mass": 0.25}


@pytest.fixture(scope="module")
def campaign(model):
    """20 poses over the workspace and the true bar's settled markers and gripper forces there."""
    truth = sim.load(**TRUE)
    pos, quat = identify.random_poses(model, 20, seed=0)
    return truth, pos, quat, identify.simulate(truth, pos, quat)


def test_shapes_fix_only_the_ratio_of_stiffness_to_weight(campaign):
    """(c E, c m) is in equilibrium in the same shape, with c times the gripper force: a fit of both needs the
    force. (Settled from the true bar's equilibria: a pose can have several, and which one a path from rest
    reaches is not scale-free, since Newton's tolerances are absolute.)"""
    truth, pos, quat, obs = campaign
    scaled = sim.with_material(truth, young=3 * TRUE["young"], mass=3 * TRUE["mass"])
    x = identify.reach(truth, pos[:4], quat[:4])
    y = jax.vmap(lambda w, p, q: identify.equilibrium(scaled, w, p, q))(x, jnp.asarray(pos[:4]), jnp.asarray(quat[:4]))
    np.testing.assert_allclose(y, x, atol=1e-9)
    force = jax.vmap(lambda v: identify.grip_force(scaled, v))(y)
    np.testing.assert_allclose(force, 3 * obs.force[:4], rtol=1e-6, atol=1e-9)
    assert float(jnp.abs(obs.force[:, 2]).max()) > 0.5  # the gripper carries a real share of the 2.5 N weight
    shapes_only = identify.Observations(obs.tcp_pos, obs.tcp_quat, obs.points)
    with pytest.raises(ValueError, match="young / mass"):
        identify.check_identifiable(("young", "mass"), shapes_only)
    with pytest.raises(ValueError, match="subset"):
        identify.check_identifiable(("damping",), obs)
    identify.check_identifiable(("young", "poisson"), shapes_only)  # E with the mass known, and nu


def test_fit_recovers_young_and_mass(model, campaign):
    """From the default 2.5 MPa and 0.2 kg: 20 noise-free shapes with forces give both within 1 % (in fact to
    round-off); with 1 mm marker noise the residual left is the noise (RMS near 1 mm) and both stay within 2 %."""
    truth, pos, quat, obs = campaign
    res = identify.fit(model, obs, progress=False)
    for p, v in TRUE.items():
        assert abs(res.values[p] / v - 1) < 0.01, res.values
        assert abs(res.values[p] / v - 1) < 1e-4, res.values
    assert res.rms_mm < 1e-3 and res.loss[-1] < 1e-6 * res.loss[0]
    assert res.history.shape[1] == 2 and np.allclose(res.history[0], [2.5e6, 0.2])
    noisy = identify.simulate(truth, pos, quat, noise_mm=1.0, seed=1)
    res1 = identify.fit(model, noisy, progress=False)
    assert 0.8 < res1.rms_mm < 1.1, res1.rms_mm
    for p, v in TRUE.items():
        assert abs(res1.values[p] / v - 1) < 0.02, res1.values


def test_young_alone_from_shapes_with_the_mass_known(campaign):
    """Shapes without forces: E is identifiable once the mass is the bar's (weighed)."""
    truth, pos, quat, obs = campaign
    known_mass = sim.with_material(sim.load(), mass=TRUE["mass"])
    shapes_only = identify.Observations(obs.tcp_pos[:8], obs.tcp_quat[:8], obs.points[:8])
    res = identify.fit(known_mass, shapes_only, ("young",), progress=False)
    assert abs(res.young / TRUE["young"] - 1) < 1e-3 and res.rms_force is None


def test_observation_files_round_trip_and_bad_ones_are_refused(campaign, tmp_path, capsys):
    _, _, _, obs = campaign
    back = identify.load(identify.save(obs, tmp_path / "obs.npz"))
    np.testing.assert_array_equal(back.points, obs.points)
    np.testing.assert_array_equal(back.force, obs.force)
    with pytest.raises(ValueError, match="no observation file"):
        identify.load(tmp_path / "missing.npz")
    np.savez(tmp_path / "short.npz", tcp_pos=np.zeros((3, 3)), points=np.zeros((3, 4, 3)))
    with pytest.raises(ValueError, match="lacks the arrays"):
        identify.load(tmp_path / "short.npz")
    np.savez(tmp_path / "nan.npz", tcp_pos=np.full((3, 3), np.nan), tcp_quat=np.zeros((3, 4)),
             points=np.zeros((3, 4, 3)))
    with pytest.raises(ValueError, match="finite"):
        identify.load(tmp_path / "nan.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="readable"):
        identify.load(tmp_path / "junk.npz")
    assert identify.main(["--data", str(tmp_path / "junk.npz"), "--no-progress"]) == 2
    assert "readable" in capsys.readouterr().out
