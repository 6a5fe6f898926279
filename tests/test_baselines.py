"""The Jacobian servo (mjx_dlo.baselines) against its definition: the damped least-squares step on the exact
Jacobian, Newton's convergence on a reachable goal, the agents' per-step limit."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mjx_dlo
from mjx_dlo import sim
from mjx_dlo.baselines import JacobianController, best_damping
from mjx_dlo.envs import goals
from mjx_dlo.envs.goals import ACTION_SCALE
from mjx_dlo.evaluate.episodes import run_episodes

pytestmark = pytest.mark.usefixtures("compile_cache")

#: TCP moves from the start whose settled shapes are the goals: one within a step's reach, one far, both inside
#: the pose box of zeta = 0 (m).
NEAR, FAR = (0.02, -0.015, -0.02), (-0.10, 0.10, -0.05)


@pytest.fixture(scope="module")
def servo(model):
    """A position environment on two goals that are settled shapes of the start moved by NEAR and FAR."""
    s0 = sim.init(model)
    shapes = [sim.features(model, sim.move_tcp(model, s0, s0.tcp_pos + jnp.array(d), s0.tcp_quat)) for d in (NEAR, FAR)]
    gs = goals.goal_set(np.stack([np.asarray(p) for p in shapes]), np.zeros((2, 2)))
    env = mjx_dlo.make("position", goals=gs, model=model, progress=False)
    return env, JacobianController(env)


def test_servo_step_is_the_damped_least_squares_step(servo):
    env, ctrl = servo
    state = env.reset_to(jnp.int32(0))
    jac = np.asarray(sim.feature_jacobian(env.model, state.sim)).reshape(12, 3)
    err = np.asarray(state.info["goal"] - sim.features(env.model, state.sim)).reshape(12)
    for lam in (0.0, 0.1, 1.0):
        want = np.linalg.solve(jac.T @ jac + lam**2 * np.eye(3), jac.T @ err)
        got = np.asarray(ctrl.step_of(ctrl.params(lam), state))
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)
    # undamped, the step is the least-squares one: the residual is orthogonal to J's columns
    dp = np.asarray(ctrl.step_of(ctrl.params(0.0), state))
    np.testing.assert_allclose(jac.T @ (jac @ dp - err), 0.0, atol=1e-10)
    # a far goal: the step is shortened to the agents' limit on its largest axis, keeping its direction
    far = env.reset_to(jnp.int32(1))
    a = np.asarray(ctrl.act(ctrl.params(), jax.tree.map(lambda x: x[None], far)))[0]
    jac_f = np.asarray(sim.feature_jacobian(env.model, far.sim)).reshape(12, 3)
    err_f = np.asarray(far.info["goal"] - sim.features(env.model, far.sim)).reshape(12)
    full = np.linalg.solve(jac_f.T @ jac_f + 0.01 * np.eye(3), jac_f.T @ err_f)
    assert np.abs(full).max() > ACTION_SCALE
    np.testing.assert_allclose(np.abs(a).max(), 1.0, rtol=1e-12)
    np.testing.assert_allclose(a * ACTION_SCALE, full * ACTION_SCALE / np.abs(full).max(), rtol=1e-9, atol=1e-12)
    with pytest.raises(ValueError, match="damping"):
        ctrl.params(float("nan"))
    with pytest.raises(ValueError, match="position environment"):
        JacobianController(mjx_dlo.make("orientation", goals=env.goals, model=env.model, progress=False))


def test_servo_converges_like_newton_on_reachable_goals(servo):
    """Undamped, the servo is Gauss-Newton on a zero-residual problem: the error falls quadratically, and the far
    goal is reached once its remaining distance is within one step."""
    env, ctrl = servo
    ep = run_episodes(env, ctrl.act, ctrl.params(0.0), np.arange(2), steps=8, on_state=True)
    err = ep.max_error.astype(np.float64)  # (2, 9) m
    near = err[0]
    assert near[0] > 0.01 and near[1] < 2e-3 and near[2] < 1e-4, near
    assert near[2] < 0.1 * near[1]  # quadratic: each error well below the previous one's square root's share
    far = err[1]
    assert far[0] > 0.1 and np.nanmin(far) < 1e-3, far
    assert ep.rejected.sum() == 0 and ep.diverged.sum() == 0


def test_best_damping_takes_the_highest_success_then_the_smallest():
    rows = [{"damping": d, "delta_cm": 3.0, "sr": s} for d, s in ((0.01, 0.9), (0.1, 0.95), (0.3, 0.95))]
    rows.append({"damping": 1.0, "delta_cm": 5.0, "sr": 1.0})  # another threshold: not looked at
    assert best_damping(rows) == 0.1
