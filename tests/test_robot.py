"""Panda kinematics (mjx_dlo.sim.robot) against MuJoCo C, MJX, finite differences and IK round trips."""

from __future__ import annotations

import inspect
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mjx_dlo.sim import robot, transforms

PANDA_XML = Path(__file__).resolve().parents[1] / "assets" / "panda.xml"
HOME = jnp.array(robot.HOME_Q)


@pytest.fixture(scope="module")
def model() -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_path(str(PANDA_XML))


@pytest.fixture(scope="module")
def arm(model) -> robot.Arm:
    return robot.arm_from_model(model)


IK_DEFAULTS = {k: inspect.signature(robot.ik).parameters[k].default for k in ("iters", "pos_tol", "rot_tol")}


@jax.jit
def _batched_ik(arm, q0, pos, quat, iters, pos_tol, rot_tol):
    # iters and tolerances traced, so every call with the same batch size shares one compilation.
    return jax.vmap(lambda q, p, qq: robot.ik(arm, q, p, qq, iters=iters, pos_tol=pos_tol, rot_tol=rot_tol))(
        q0, pos, quat
    )


def solve(arm, q0, pos, quat, **kw) -> robot.IKResult:
    """Batched IK over targets pos (n, 3), quat (n, 4) from q0 (7,) or (n, 7).

    The batch is padded to a multiple of 256 so that all tests share two compilations.
    """
    n = len(pos)
    pad = lambda x: jnp.concatenate([x, jnp.broadcast_to(x[:1], (-n % 256, *x.shape[1:]))])  # noqa: E731
    q0 = jnp.broadcast_to(jnp.asarray(q0), (n, 7))
    res = _batched_ik(arm, pad(q0), pad(jnp.asarray(pos)), pad(jnp.asarray(quat)), **(IK_DEFAULTS | kw))
    return jax.tree.map(lambda x: x[:n], res)


def random_q(arm: robot.Arm, n: int, seed: int = 0) -> np.ndarray:
    lo, hi = np.asarray(arm.jnt_range).T
    return np.random.default_rng(seed).uniform(lo, hi, (n, 7))


def mj_tcp(m: mujoco.MjModel, q: np.ndarray, adr=slice(0, 7), site="tcp") -> tuple[np.ndarray, np.ndarray]:
    d = mujoco.MjData(m)
    d.qpos[adr] = q
    mujoco.mj_kinematics(m, d)
    s = m.site(site).id
    return d.site_xpos[s].copy(), d.site_xmat[s].reshape(3, 3).copy()


def test_model_file(model):
    assert (model.nq, model.nv, model.nu) == (7, 7, 0)
    assert np.all(model.geom_contype == 0) and np.all(model.geom_conaffinity == 0)
    assert np.all(model.jnt_limited == 1)
    np.testing.assert_allclose(model.key("home").qpos, robot.HOME_Q, atol=1e-7)
    spec_model = mujoco.MjSpec.from_file(str(PANDA_XML)).compile()
    np.testing.assert_array_equal(spec_model.body_pos, model.body_pos)


def test_home_pose(arm, model):
    p, r = robot.tcp_pose(arm, HOME)
    np.testing.assert_allclose(p, [0.5545, 0.0, 0.5211], atol=1e-3)
    np.testing.assert_allclose(r[:, 2], [0.0, 0.0, -1.0], atol=1e-6)  # approach axis points down
    np.testing.assert_allclose(r, np.diag([1.0, -1.0, -1.0]), atol=1e-6)  # = R_x(pi)
    p_mj, _ = mj_tcp(model, model.key("home").qpos)
    np.testing.assert_allclose(p_mj, [0.5545, 0.0, 0.5211], atol=1e-3)


def test_tcp_pose_matches_mujoco(arm, model):
    qs = random_q(arm, 50)
    ps, rs = jax.jit(jax.vmap(lambda q: robot.tcp_pose(arm, q)))(jnp.asarray(qs))
    ps_q, quats = jax.jit(jax.vmap(lambda q: robot.tcp_pose_quat(arm, q)))(jnp.asarray(qs))
    for q, p, r, p_q, quat in zip(qs, ps, rs, ps_q, quats, strict=True):
        p_mj, r_mj = mj_tcp(model, q)
        np.testing.assert_allclose(p, p_mj, atol=1e-10)
        np.testing.assert_allclose(r, r_mj, atol=1e-10)
        np.testing.assert_allclose(p_q, p_mj, atol=1e-10)
        quat_mj = np.zeros(4)
        mujoco.mju_mat2Quat(quat_mj, r_mj.ravel())
        np.testing.assert_allclose(quat, quat_mj * np.sign(quat_mj[0]), atol=1e-10)


def test_arm_inside_a_larger_model():
    """Scene-like model: other bodies and dofs before the arm, and the base moved and rotated."""
    scene = mujoco.MjSpec()
    box = scene.worldbody.add_body(name="box", pos=[1, 0, 1])
    box.add_freejoint()
    box.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.05] * 3)
    frame = scene.worldbody.add_frame(pos=[0.1, -0.2, 0.3], quat=[np.cos(0.3), 0, 0, np.sin(0.3)])
    frame.attach_body(mujoco.MjSpec.from_file(str(PANDA_XML)).body("link0"), "arm/", "")
    m = scene.compile()
    with pytest.raises(ValueError, match="link1"):  # names are looked up as given
        robot.arm_from_model(m)
    arm = robot.arm_from_model(m, prefix="arm/")
    assert arm.qpos_adr == tuple(range(7, 14)) and arm.dof_adr == tuple(range(6, 13))
    for q in random_q(arm, 5, seed=3):
        p_mj, r_mj = mj_tcp(m, q, list(arm.qpos_adr), "arm/tcp")
        p, r = robot.tcp_pose(arm, jnp.asarray(q))
        np.testing.assert_allclose(p, p_mj, atol=1e-10)
        np.testing.assert_allclose(r, r_mj, atol=1e-10)


def test_tcp_pose_matches_mjx():
    """The JAX chain read from the full scene (flex included) equals MJX's kinematics on the rigid arm
    (the same scene with the flex removed through MjSpec; MJX refuses flex models)."""
    from mujoco import mjx

    from mjx_dlo.sim import scene

    full = scene.load()
    rigid = scene.rigid_arm_model()
    assert rigid.nflex == 0 and rigid.nq == 7
    mx = mjx.put_model(rigid)
    dx = mjx.make_data(mx)
    qs = jnp.asarray(np.vstack([robot.HOME_Q, random_q(full.arm, 2, seed=1)]))
    out = jax.jit(jax.vmap(lambda q: mjx.kinematics(mx, dx.replace(qpos=q))))(qs)
    s = rigid.site("tcp").id
    ps, rs = jax.vmap(lambda q: robot.tcp_pose(full.arm, q))(qs)
    np.testing.assert_allclose(ps, out.site_xpos[:, s], atol=1e-6)
    np.testing.assert_allclose(rs, out.site_xmat[:, s].reshape(-1, 3, 3), atol=1e-6)


def test_jacobian_matches_finite_differences_and_mujoco(arm, model):
    d = mujoco.MjData(model)
    jacp, jacr = np.zeros((3, 7)), np.zeros((3, 7))
    jac_fn = jax.jit(lambda q: robot.tcp_jacobian(arm, q))
    pose = jax.jit(lambda q: robot.tcp_pose(arm, q))
    jac_pos = jax.jit(jax.jacfwd(lambda q: robot.tcp_pose(arm, q)[0]))  # autodiff reference
    h = 1e-6
    for q in random_q(arm, 10, seed=2):
        jac = np.asarray(jac_fn(jnp.asarray(q)))
        fd = np.zeros((6, 7))
        for j in range(7):
            dq = np.zeros(7)
            dq[j] = h
            (pp, rp), (pm, rm) = pose(jnp.asarray(q + dq)), pose(jnp.asarray(q - dq))
            fd[:3, j] = (pp - pm) / (2 * h)
            fd[3:, j] = transforms.rotation_error(rp, rm) / (2 * h)  # world angular velocity
        np.testing.assert_allclose(jac, fd, atol=1e-7)
        np.testing.assert_allclose(jac[:3], jac_pos(jnp.asarray(q)), atol=1e-12)

        d.qpos[:] = q
        mujoco.mj_kinematics(model, d)
        mujoco.mj_comPos(model, d)
        mujoco.mj_jacSite(model, d, jacp, jacr, model.site("tcp").id)
        np.testing.assert_allclose(jac, np.vstack([jacp, jacr]), atol=1e-10)


def test_ik_reaches_workspace(arm):
    pos, quat = robot.sample_workspace_poses(jax.random.PRNGKey(0), 2048)
    res = solve(arm, HOME, pos, quat)
    # A long solve tells which targets are reachable at all: those it solves to 1 um / 1 urad
    # (targets just out of reach end at a least-squares compromise instead).
    careful = solve(arm, HOME, pos, quat, iters=150, pos_tol=1e-6, rot_tol=1e-6)
    reachable = np.asarray(careful.ok)
    assert reachable.mean() > 0.85
    # Every reachable target is reached by the default solve, well converged, within the limits.
    assert np.all(res.ok[reachable])
    assert res.pos_error[reachable].max() < 1e-3
    assert res.rot_error[reachable].max() < np.radians(0.5)
    lo, hi = np.asarray(arm.jnt_range).T
    assert np.all((res.q >= lo) & (res.q <= hi))
    # The reported pose errors are the true ones (MuJoCo-independent check via FK).
    p, r = jax.jit(jax.vmap(lambda q: robot.tcp_pose(arm, q)))(res.q)
    np.testing.assert_allclose(res.pos_error, np.linalg.norm(p - pos, axis=-1), atol=1e-12)
    # At least 90 % of the box is accepted under the product tolerance (1 cm); ~9 % of it (the far,
    # high corners with the hand tilted) cannot be reached by the Panda from any start.
    assert res.ok.mean() >= 0.90
    assert set(np.unique(res.reason[~res.ok])) <= {1, 2, 3}


def test_ik_rejects_unreachable(arm):
    # Reachable only with joint 2 beyond its limit (1.7628 rad): the unlimited solve reaches it.
    q = np.array(robot.HOME_Q)
    q[1] = 2.2
    p_lim, quat_lim = robot.tcp_pose_quat(arm, jnp.asarray(q))
    pos = jnp.stack([jnp.array([2.0, 0.0, 0.5]), p_lim])  # 2 m away; joint-limited
    quat = jnp.stack([jnp.array([0.0, 1.0, 0.0, 0.0]), quat_lim])
    res = solve(arm, HOME, pos, quat)
    assert not np.any(res.ok)
    assert [robot.REASONS[i] for i in res.reason] == ["position error", "joint limit"]
    assert res.pos_error[0] > 1.0
    lo, hi = np.asarray(arm.jnt_range).T
    assert np.all(np.isfinite(res.q)) and np.all((res.q >= lo) & (res.q <= hi))


def test_ik_non_finite_input(arm):
    pos, quat = jnp.array([0.5, 0.0, 0.4]), jnp.array([0.0, 1.0, 0.0, 0.0])
    cases = [  # (q0, pos, quat): NaN position, inf quaternion, zero quaternion, NaN start, and a good one
        (HOME, pos.at[0].set(jnp.nan), quat),
        (HOME, pos, quat.at[2].set(jnp.inf)),
        (HOME, pos, jnp.zeros(4)),
        (HOME.at[3].set(jnp.nan), pos, quat),
        (HOME, pos, quat),
    ]
    q0s, ps, qqs = (jnp.stack(c) for c in zip(*cases, strict=True))
    res = solve(arm, q0s, ps, qqs)
    np.testing.assert_array_equal(res.reason, [4, 4, 4, 4, 0])
    np.testing.assert_array_equal(res.ok, [False] * 4 + [True])
    assert np.all(np.isfinite(res.q))
    np.testing.assert_array_equal(res.q[:3], np.broadcast_to(HOME, (3, 7)))  # q0 returned unchanged


def test_check_pose_input():
    pos, quat = robot.check_pose_input([0.5, 0.0, 0.4], [1.0, 0.0, 0.0, 0.0])
    assert pos.shape == (3,) and quat.shape == (4,)
    assert robot.check_pose_input(np.zeros((5, 3)), np.ones((5, 4)))[0].shape == (5, 3)
    with pytest.raises(ValueError, match="position"):
        robot.check_pose_input([0.5, 0.0], [1.0, 0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="quaternion"):
        robot.check_pose_input([0.5, 0.0, 0.4], [1.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="batch"):
        robot.check_pose_input(np.zeros((5, 3)), np.ones((4, 4)))


def test_ik_early_exit_equals_one_by_one_and_the_full_solve(arm):
    """IK stops when no joint moves (``step_tol``): under vmap each target keeps the configuration at which it
    stopped, so the batch equals solving target by target, and stopping early changes the result by
    round-off only against running all the iterations (step_tol=-1 disables the exit)."""
    pos, quat = robot.sample_workspace_poses(jax.random.PRNGKey(3), 16)
    pos = pos.at[0].set(jnp.array([2.0, 0.0, 0.5]))  # one unreachable target: the batch's slowest member
    batched = jax.jit(jax.vmap(lambda p, qq: robot.ik(arm, HOME, p, qq)))(pos, quat)
    one = jax.jit(lambda p, qq: robot.ik(arm, HOME, p, qq))
    for i in range(len(pos)):
        single = one(pos[i], quat[i])
        np.testing.assert_allclose(batched.q[i], single.q, rtol=0, atol=1e-12)
        assert int(batched.reason[i]) == int(single.reason)
    full = jax.jit(jax.vmap(lambda p, qq: robot.ik(arm, HOME, p, qq, step_tol=-1.0)))(pos, quat)
    ok = np.asarray(batched.ok)
    assert ok[1:].sum() >= 12 and not ok[0]
    np.testing.assert_array_equal(ok, np.asarray(full.ok))
    np.testing.assert_allclose(batched.q[ok], full.q[ok], rtol=0, atol=1e-10)


def test_vmap_256(arm):
    qs = jnp.asarray(random_q(arm, 256, seed=4))
    assert jax.jit(jax.vmap(lambda q: robot.tcp_jacobian(arm, q)))(qs).shape == (256, 6, 7)
    p, r = jax.vmap(lambda q: robot.tcp_pose(arm, q))(qs)
    assert p.shape == (256, 3) and r.shape == (256, 3, 3)
    pos, quat = robot.sample_workspace_poses(jax.random.PRNGKey(1), 256)
    res = solve(arm, HOME, pos, quat)
    assert res.q.shape == (256, 7) and res.ok.shape == (256,) and res.reason.dtype == jnp.int32


def test_transforms():
    rng = np.random.default_rng(5)
    for _ in range(20):
        a, b = rng.normal(size=4), rng.normal(size=4)
        a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
        ab = np.zeros(4)
        mujoco.mju_mulQuat(ab, a, b)
        np.testing.assert_allclose(transforms.quat_mul(a, b), ab, atol=1e-12)
        mat = np.zeros(9)
        mujoco.mju_quat2Mat(mat, a)
        np.testing.assert_allclose(transforms.quat_to_mat(a), mat.reshape(3, 3), atol=1e-12)
        np.testing.assert_allclose(transforms.mat_to_quat(mat.reshape(3, 3)), a * np.sign(a[0]), atol=1e-12)
        # Log map: rotating r_b by the error vector gives r_a, including angles near pi.
        ra, rb = transforms.quat_to_mat(a), transforms.quat_to_mat(b)
        e = transforms.rotation_error(ra, rb)
        angle = np.linalg.norm(e)
        np.testing.assert_allclose(transforms.axis_angle_to_mat(e / angle, angle) @ rb, ra, atol=1e-12)
    near_pi = np.pi - 1e-9
    np.testing.assert_allclose(transforms.mat_to_axis_angle(transforms.rot_z(near_pi)), [0, 0, near_pi])
    np.testing.assert_allclose(transforms.mat_to_axis_angle(np.eye(3)), np.zeros(3))
