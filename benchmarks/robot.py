"""Panda kinematics: pure JAX (jit + vmap) against MuJoCo C looped in Python, on the same poses.

Run from the repository root:  python -m benchmarks.robot [--n 256] [--reps 50]
Times are medians over ``reps`` calls after compilation (``block_until_ready``), per batch of n.
"""

from __future__ import annotations

import argparse
import inspect
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from mjx_dlo.sim import robot

PANDA_XML = Path(__file__).resolve().parents[1] / "assets" / "panda.xml"


def median_time(fn, reps: int) -> float:
    """Median wall time (s) of ``fn()`` over ``reps`` calls, after one warm-up call."""
    jax.block_until_ready(fn())
    times = []
    for _ in range(reps):
        t = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t)
    return float(np.median(times))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--n", type=int, default=256, help="poses per batch")
    parser.add_argument("--reps", type=int, default=50)
    args = parser.parse_args()

    m = mujoco.MjModel.from_xml_path(str(PANDA_XML))
    d = mujoco.MjData(m)
    arm = robot.arm_from_model(m)
    lo, hi = np.asarray(arm.jnt_range).T
    qs_np = np.random.default_rng(0).uniform(lo, hi, (args.n, 7))
    qs = jnp.asarray(qs_np)
    pos, quat = robot.sample_workspace_poses(jax.random.PRNGKey(0), args.n)
    home = jnp.broadcast_to(jnp.asarray(robot.HOME_Q), (args.n, 7))

    fk = jax.jit(jax.vmap(lambda q: robot.tcp_pose(arm, q)))
    jac = jax.jit(jax.vmap(lambda q: robot.tcp_jacobian(arm, q)))
    ik = jax.jit(jax.vmap(lambda q0, p, qq: robot.ik(arm, q0, p, qq)))
    site = m.site("tcp").id
    jacp, jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))

    def mj_fk():
        out = np.empty((args.n, 3))
        for i, q in enumerate(qs_np):
            d.qpos[:] = q
            mujoco.mj_kinematics(m, d)
            out[i] = d.site_xpos[site]
        return out

    def mj_jac():
        out = np.empty((args.n, 6, m.nv))
        for i, q in enumerate(qs_np):
            d.qpos[:] = q
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)  # mj_jacSite needs cdof / subtree_com
            mujoco.mj_jacSite(m, d, jacp, jacr, site)
            out[i, :3], out[i, 3:] = jacp, jacr
        return out

    kw = {
        k: p.default for k, p in inspect.signature(robot.ik).parameters.items() if k not in "arm q0 pos quat"
    }

    def mj_ik(iters=kw["iters"], damping=kw["damping"], rot_weight=kw["rot_weight"], max_step=kw["max_step"]):
        """The same limited DLS iteration as robot.ik, on mj_kinematics + mj_jacSite (no free solve)."""
        w = np.array([1.0, 1.0, 1.0, rot_weight, rot_weight, rot_weight])
        out, dquat, err_quat = np.empty((args.n, 7)), np.zeros(4), np.zeros(4)
        for i, (p_t, q_t) in enumerate(zip(np.asarray(pos), np.asarray(quat), strict=True)):
            q = np.array(robot.HOME_Q)
            for _ in range(iters):
                d.qpos[:] = q
                mujoco.mj_kinematics(m, d)
                mujoco.mj_comPos(m, d)
                mujoco.mj_jacSite(m, d, jacp, jacr, site)
                mujoco.mju_mat2Quat(dquat, d.site_xmat[site])
                mujoco.mju_negQuat(dquat, dquat)
                mujoco.mju_mulQuat(err_quat, q_t, dquat)  # q_target * q^-1, world frame
                rot = np.zeros(3)
                mujoco.mju_quat2Vel(rot, err_quat, 1.0)
                e = w * np.concatenate([p_t - d.site_xpos[site], rot])
                j = w[:, None] * np.vstack([jacp, jacr])
                blocked = ((q <= lo) & (j.T @ e < 0)) | ((q >= hi) & (j.T @ e > 0))
                j[:, blocked] = 0.0
                dq = j.T @ np.linalg.solve(j @ j.T + damping**2 * np.eye(6), e)
                q = np.clip(q + dq * min(1.0, max_step / (np.abs(dq).max() + 1e-12)), lo, hi)
            out[i] = q
        return out

    np.testing.assert_allclose(jac(qs), mj_jac(), atol=1e-10)  # same numbers before timing them
    res = ik(home, pos, quat)
    q_mj = mj_ik()
    converged = np.asarray(res.pos_error < 1e-6)  # (targets just out of reach drift in the null space)
    agree = np.abs(q_mj - np.asarray(res.q))[converged].max()
    t_mj_fk, t_mj_jac = median_time(mj_fk, args.reps), median_time(mj_jac, args.reps)
    t_mj_ik = median_time(mj_ik, max(1, args.reps // 10))
    rows = [
        ("tcp_pose      (jax jit+vmap)", median_time(lambda: fk(qs), args.reps), t_mj_fk),
        ("mj_kinematics (C, python loop)", t_mj_fk, t_mj_fk),
        ("tcp_jacobian  (jax jit+vmap)", median_time(lambda: jac(qs), args.reps), t_mj_jac),
        ("mj_kinematics+mj_comPos+mj_jacSite (C, loop)", t_mj_jac, t_mj_jac),
        (
            f"ik, {kw['iters']} iters  (jax jit+vmap, limited + free)",
            median_time(lambda: ik(home, pos, quat), args.reps),
            t_mj_ik,
        ),
        (f"ik, {kw['iters']} iters  (C + numpy loop, limited only)", t_mj_ik, t_mj_ik),
    ]
    print(f"Panda kinematics, batch of {args.n}, {jax.devices()[0].platform}, median of {args.reps}")
    print(f"{'':46s} {'ms/batch':>9s} {'us/pose':>8s} {'speed-up vs C':>14s}")
    for name, t, ref in rows:
        print(f"{name:46s} {t * 1e3:9.3f} {t / args.n * 1e6:8.2f} {ref / t:14.1f}")
    print(
        f"ik: {float(res.ok.mean()):.1%} of the workspace targets accepted, "
        f"max error of accepted {float(res.pos_error[res.ok].max()) * 1e3:.2f} mm, "
        f"{float(np.degrees(res.rot_error[res.ok].max())):.3f} deg; "
        f"max |q_jax - q_C| on converged targets {agree:.1e} rad"
    )


if __name__ == "__main__":
    main()
