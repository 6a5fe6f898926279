"""Control steps per second on MJX-Warp (``mujoco_warp``) on the CPU, batched over worlds, against MuJoCo C.

The control step is the one of :class:`mjx_dlo.sim.mujoco.MujocoBackend` (and of ``benchmarks/sim.py``):
IK on the host per world, the joint path in ``sim.joint_path_substeps`` sub-steps (one step each, the arm
written kinematically before and after every step), then settling until the fastest bar vertex is slower
than ``settle_tol`` (1e-4 m/s). Warp runs the sub-steps and the settle loop for all worlds at once; a batch
keeps stepping until its last world has settled, and a world that settled before the last one is put back to
its state at its own settling step (what MuJoCo C returns). Every engine gets the
same random TCP commands (``benchmarks.common.commands``, gripper down); one untimed warm-up control step comes
first. Warp steps a copy of the backend's model with the CG solver, since its discrete integrator refuses
Newton for a flex attached to the arm; MuJoCo C keeps Newton. Also reported: Warp's settled feature points
against MuJoCo C's (and the JAX engine's), per world the largest coordinate difference, median and max over worlds
(more than 1 cm apart: buckled to the other side, counted). The default timestep is 1 s, where MuJoCo C's
settled shapes are within 0.4 mm of the JAX equilibrium in 90% of control steps (``benchmarks/sim.py`` times
MuJoCo C at 2 s), and the timestep of the figures in ``benchmarks/RESULTS.md``, "MJX-Warp on the CPU".

    taskset -c 0 python -m benchmarks.warp                                   # worlds 1 16, 2 steps, 2000 iterations
    taskset -c 0 python -m benchmarks.warp --worlds 2 --steps 1 --iterations 200 --no-jax   # quick look
    taskset -c 0 python -m benchmarks.warp --worlds 1 16 --steps 2 --iterations 2000 500 200   # PCG sweep

Needs the optional extra: ``pip install -e ".[warp]"`` (mujoco-warp, warp-lang).
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import os
import platform
import time

import numpy as np

from benchmarks.common import DOWN, commands

INSTALL_HINT = 'MJX-Warp is not installed: pip install -e ".[warp]"  (mujoco-warp, warp-lang)'
BRANCH_MM = 10.0  # worlds whose feature points are more than 1 cm apart buckled to the other side


@dataclasses.dataclass
class WarpWorlds:
    """A batch of Warp worlds and the host-side state the control step needs.

    ``qpos`` and ``qvel`` are numpy views of the Warp arrays (shared memory on the CPU device), so writing them
    writes the worlds. ``arm_q`` is the arm's joint vector in float64 (the kinematic input, kept on the host).
    """

    m: object  # mujoco_warp Model
    d: object  # mujoco_warp Data
    qpos: np.ndarray  # (nworld, nq) float32 view
    qvel: np.ndarray  # (nworld, nv) float32 view
    arm_q: np.ndarray  # (nworld, 7) float64


def warp_model(backend, iterations: int):
    """(MjModel, mujoco_warp Model): a deepcopy of the backend's model with solver CG and ``iterations``."""
    import mujoco
    import mujoco_warp as mjw

    mjm = copy.deepcopy(backend.m)
    mjm.opt.solver = mujoco.mjtSolver.mjSOL_CG
    mjm.opt.iterations = iterations
    return mjm, mjw.put_model(mjm)


def warp_worlds(backend, mjm, wm, nworld: int) -> WarpWorlds:
    """``nworld`` worlds at the backend's initial state."""
    import mujoco
    import mujoco_warp as mjw

    s = backend.init()
    d = mujoco.MjData(mjm)
    d.qpos[:], d.qvel[:] = s.qpos, s.qvel
    wd = mjw.put_data(mjm, d, nworld=nworld)
    qpos, qvel = wd.qpos.numpy(), wd.qvel.numpy()
    if not (np.shares_memory(qpos, wd.qpos.numpy()) and np.shares_memory(qvel, wd.qvel.numpy())):
        raise RuntimeError("Warp's qpos/qvel are not host views (not the CPU device?)")
    return WarpWorlds(wm, wd, qpos, qvel, np.tile(backend.arm_q(s), (nworld, 1)))


def warp_move_tcp(backend, w: WarpWorlds, pos, quat, max_settle_steps: int, keep_stepping: bool = False) -> dict:
    """One control step for all worlds: host IK per world, the joint path sub-steps, then settle.

    The batch steps until every world has met the speed criterion after its path. A world that met it before
    the others keeps stepping with them, but its state is put back to the one at that step afterwards (what
    ``MujocoBackend.move_tcp`` returns), unless ``keep_stepping``: then it ends with the batch's last step.

    Returns per-world ``steps`` (steps until the world first met the speed criterion after its path, as
    ``MujocoBackend.move_tcp`` counts them), ``settled``, ``rejected``, and ``batch_steps`` (steps the batch ran).
    """
    import mujoco_warp as mjw
    import warp as wp

    from mjx_dlo import sim

    n_world = len(w.arm_q)
    pos, quat = sim.check_command(pos, quat, (n_world,))
    q0 = w.arm_q.copy()
    q1 = q0.copy()
    nsub = np.zeros(n_world, dtype=int)
    rejected = np.zeros(n_world, dtype=bool)
    for i in range(n_world):  # IK on the host, per world, as the backend does
        res, nsub[i] = backend.joint_path(q0[i], pos[i], quat[i])
        if not bool(res.ok):
            rejected[i] = True  # the arm stays; the world just keeps settling
            continue
        q1[i] = np.asarray(res.q)

    h = float(backend.m.opt.timestep)
    arm_q, arm_v = backend.arm_qpos, backend.arm_dofs
    frac = lambda k: (np.minimum(k, nsub) / np.maximum(nsub, 1))[:, None]  # noqa: E731  path fraction at step k
    steps = np.where((nsub == 0) & (backend.max_speed(w.qvel) < backend.settle_tol), 0, -1)
    snap_qpos, snap_qvel = w.qpos.copy(), w.qvel.copy()  # each world's state when it settled
    k = 0
    while np.any(steps < 0) and k < nsub.max() + max_settle_steps:
        k += 1
        q_prev, qk = q0 + frac(k - 1) * (q1 - q0), q0 + frac(k) * (q1 - q0)  # past its path a world holds q1
        w.qpos[:, arm_q], w.qvel[:, arm_v] = q_prev, (qk - q_prev) / h
        mjw.step(w.m, w.d)
        wp.synchronize()
        w.qpos[:, arm_q], w.qvel[:, arm_v] = qk, 0.0
        done = (steps < 0) & (k >= nsub) & (backend.max_speed(w.qvel) < backend.settle_tol)
        steps[done] = k
        snap_qpos[done], snap_qvel[done] = w.qpos[done], w.qvel[done]
    if not keep_stepping:
        settled = steps >= 0
        w.qpos[settled], w.qvel[settled] = snap_qpos[settled], snap_qvel[settled]
    w.arm_q[:] = q1
    finite = np.all(np.isfinite(w.qpos), axis=1)
    return {"steps": np.where(steps < 0, k, steps), "settled": (steps >= 0) & finite, "rejected": rejected,
            "finite": finite, "batch_steps": k}


def warp_features(backend, w: WarpWorlds) -> np.ndarray:
    """(nworld, 4, 3) feature points of the Warp worlds (kinematics by the backend, in float64)."""
    from mjx_dlo.sim.mujoco import MjState

    return np.stack([backend.features(MjState(q.astype(np.float64), v.astype(np.float64)))
                     for q, v in zip(w.qpos, w.qvel, strict=True)])


def bench_warp(backend, mjm, wm, n_world: int, steps: int, max_settle_steps: int,
               keep_stepping: bool = False) -> tuple[dict, np.ndarray]:
    cmd = commands(n_world, steps + 1)
    quat = np.broadcast_to(DOWN, (n_world, 4))
    w = warp_worlds(backend, mjm, wm, n_world)
    t0 = time.perf_counter()
    warp_move_tcp(backend, w, cmd[0], quat, max_settle_steps, keep_stepping)  # warm-up (untimed)
    warmup_s = time.perf_counter() - t0
    per_world, batch, unsettled, rejected, finite = [], [], 0, 0, True
    t0 = time.perf_counter()
    for k in range(1, steps + 1):
        out = warp_move_tcp(backend, w, cmd[k], quat, max_settle_steps, keep_stepping)
        per_world += list(out["steps"])
        batch.append(out["batch_steps"])
        unsettled += int(np.sum(~out["settled"]))
        rejected += int(np.sum(out["rejected"]))
        finite &= bool(np.all(out["finite"]))
    wall = time.perf_counter() - t0
    row = {
        "engine": f"MJX-Warp CPU, CG, iterations={mjm.opt.iterations}" + (", keep stepping" if keep_stepping else ""),
        "worlds": n_world,
        "ctrl_steps_per_s": n_world * steps / wall,
        "steps_per_ctrl": float(np.mean(per_world)),
        "batch_steps_per_ctrl": float(np.mean(batch)),
        "unsettled": unsettled,
        "rejected": rejected,
        "finite": finite,
        "warmup_s": warmup_s,
    }
    return row, warp_features(backend, w)


def bench_c(backend, n_world: int, steps: int, label: str) -> tuple[dict, np.ndarray]:
    """The same control steps on MuJoCo C (``backend.move_tcp_batch``), one thread."""
    cmd = commands(n_world, steps + 1)
    quat = np.broadcast_to(DOWN, (n_world, 4))
    states = [backend.init() for _ in range(n_world)]
    t0 = time.perf_counter()
    states = backend.move_tcp_batch(states, cmd[0], quat)  # warm-up: compiles the (JAX) IK
    warmup_s = time.perf_counter() - t0
    nsteps, warn, unsettled, rejected = [], 0, 0, 0
    t0 = time.perf_counter()
    for k in range(1, steps + 1):
        states = backend.move_tcp_batch(states, cmd[k], quat)
        nsteps += [s.steps for s in states]
        warn += sum(s.warnings for s in states)
        unsettled += sum(not s.settled for s in states)
        rejected += sum(s.rejected for s in states)
    wall = time.perf_counter() - t0
    row = {
        "engine": label,
        "worlds": n_world,
        "ctrl_steps_per_s": n_world * steps / wall,
        "steps_per_ctrl": float(np.mean(nsteps)),
        "batch_steps_per_ctrl": None,
        "unsettled": unsettled,
        "rejected": rejected,
        "warnings": warn,
        "warmup_s": warmup_s,
    }
    return row, np.stack([backend.features(s) for s in states])


def feature_diff(a: np.ndarray, b: np.ndarray | None) -> tuple[float, int, float] | None:
    """Per world the largest coordinate difference, mm: (median over worlds, worlds more than 1 cm apart, max)."""
    if b is None:
        return None
    d = np.abs(a - b).max(axis=(1, 2)) * 1e3
    return float(np.median(d)), int(np.sum(d > BRANCH_MM)), float(d.max())


def _fmt_diff(d: tuple[float, int, float] | None) -> str:
    if d is None:
        return "-"
    return f"{d[0]:.4f} / {d[2]:.4g}" + (f" ({d[1]} > 1 cm)" if d[1] else "")


def main() -> None:
    from mjx_dlo.sim import mujoco as mujoco_backend

    default_iterations = mujoco_backend.MujocoBackend.__init__.__kwdefaults__["iterations"]
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--worlds", type=int, nargs="+", default=[1, 16], help="batch sizes (Warp nworld)")
    ap.add_argument("--steps", type=int, default=2, help="timed control steps per batch size")
    ap.add_argument("--timestep", type=float, default=1.0,
                    help="MuJoCo timestep, s, for C and Warp (default: 1 s, the timestep of the figures in "
                         "benchmarks/RESULTS.md)")
    ap.add_argument("--iterations", type=int, nargs="+", default=[default_iterations],
                    help="Warp PCG iterations (opt.iterations); several: a sweep (MuJoCo C keeps its own)")
    ap.add_argument("--max-settle-steps", type=int, default=200,
                    help="give up settling after this many steps (C and Warp)")
    ap.add_argument("--keep-stepping", action="store_true",
                    help="Warp worlds that settled before the batch's last world end at the batch's last step "
                         "(default: at their state when they settled, what MuJoCo C returns)")
    ap.add_argument("--no-jax", action="store_true", help="skip the JAX engine (its time and feature points)")
    ap.add_argument("--no-c-cg", action="store_true",
                    help="skip the reference run of MuJoCo C on Warp's model (CG, same iterations)")
    args = ap.parse_args()

    try:
        import mujoco_warp as mjw
        import warp as wp
    except ImportError as e:
        raise SystemExit(f"{INSTALL_HINT}\n({e})") from None
    import mujoco

    from mjx_dlo import sim

    wp.config.log_level = 30  # warnings only: no line per loaded kernel module
    wp.init()
    wp.set_device("cpu")

    print(f"# benchmarks/warp.py  {time.strftime('%Y-%m-%d %H:%M')}  {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} cores (affinity: {len(os.sched_getaffinity(0))}), python {platform.python_version()}")
    print(f"mujoco {mujoco.__version__}, mujoco_warp {getattr(mjw, '__version__', '?')}, warp {wp.__version__} "
          f"on {wp.get_device()}; kernel cache {wp.config.kernel_cache_dir}")

    model = sim.load()
    backend = mujoco_backend.MujocoBackend(model, timestep=args.timestep, max_settle_steps=args.max_settle_steps,
                                           threads=1)
    o = backend.m.opt
    print(f"MuJoCo C: MujocoBackend(timestep={args.timestep:g}, settle_tol={backend.settle_tol:g}), one thread, "
          f"solver {mujoco.mjtSolver(o.solver).name}, iterations {o.iterations}, tolerance {o.tolerance:g}.")
    print("MJX-Warp: a deepcopy of backend.m with solver switched to mjSOL_CG (Warp refuses Newton: 'discrete "
          "integrator: flex with general attachments requires solver=CG'), float32; put_model clamps tolerance "
          "to >= 1e-6, and on the CPU every step runs all opt.iterations PCG rounds.")

    # compile: put_model + the first step of the process (kernel build, or kernel cache load)
    t0 = time.perf_counter()
    mjm, wm = warp_model(backend, args.iterations[0])
    put_s = time.perf_counter() - t0
    w = warp_worlds(backend, mjm, wm, 1)
    t0 = time.perf_counter()
    mjw.step(wm, w.d)
    wp.synchronize()
    first_s = time.perf_counter() - t0
    print(f"Warp compile: put_model {put_s:.2f} s, first step {first_s:.2f} s (kernel build or cache load + one "
          f"step at iterations={args.iterations[0]}); Warp tolerance {float(wm.opt.tolerance.numpy().ravel()[0]):g}")
    del w

    rows = []
    for n in args.worlds:
        print(f"\n## {n} worlds, {args.steps} timed control steps (+1 warm-up)", flush=True)
        c_row, c_feat = bench_c(backend, n, args.steps, "MuJoCo C (Newton), 1 thread")
        jax_feat = None
        if not args.no_jax:
            from benchmarks.sim import bench_jax

            j = bench_jax(n, args.steps)
            jax_feat = np.asarray(j["features"])
            rows.append({"engine": "JAX jit(vmap(move_tcp))", "worlds": n, "ctrl_steps_per_s": j["ctrl_steps_per_s"],
                         "steps_per_ctrl": None, "batch_steps_per_ctrl": None, "newton": j["newton_iters_mean"],
                         "unsettled": j["diverged"], "rejected": j["rejected"], "warmup_s": j["compile_s"],
                         "diff_c": feature_diff(jax_feat, c_feat), "diff_jax": None})
        c_row.update(diff_c=None, diff_jax=feature_diff(c_feat, jax_feat))
        rows.append(c_row)
        print(c_row, flush=True)
        for it in args.iterations:
            mjm, wm = warp_model(backend, it)
            row, feat = bench_warp(backend, mjm, wm, n, args.steps, args.max_settle_steps, args.keep_stepping)
            row.update(diff_c=feature_diff(feat, c_feat), diff_jax=feature_diff(feat, jax_feat),
                       worlds_vs_c_mm=np.round(np.abs(feat - c_feat).max(axis=(1, 2)) * 1e3, 4).tolist())
            rows.append(row)
            print(row, flush=True)
            if not args.no_c_cg:  # MuJoCo C on Warp's model: separates float32/engine from CG/iterations
                cg = mujoco_backend.MujocoBackend(model, timestep=args.timestep, iterations=it,
                                                  max_settle_steps=args.max_settle_steps, threads=1)
                cg.m.opt.solver = mujoco.mjtSolver.mjSOL_CG
                cg_row, cg_feat = bench_c(cg, n, args.steps, f"MuJoCo C, CG, iterations={it} (Warp's model)")
                cg_row.update(diff_c=feature_diff(cg_feat, c_feat), diff_jax=feature_diff(cg_feat, jax_feat),
                              warp_diff=feature_diff(feat, cg_feat))
                rows.append(cg_row)
                print(cg_row, flush=True)
        for r in rows:
            if r["worlds"] == n:
                r["ratio"] = r["ctrl_steps_per_s"] / c_row["ctrl_steps_per_s"]

    print(f"\nTimestep {args.timestep:g} s, settle_tol {backend.settle_tol:g} m/s, "
          f"commands: benchmarks.common.commands, {args.steps} timed control steps; all on the cores in this "
          f"process's affinity.")
    print("Feature points: per world the largest coordinate difference of the 4 settled feature points, median / max "
          "over worlds, mm (worlds more than 1 cm apart, i.e. on the other buckling branch, in brackets). Steps: "
          "mj_step / mujoco_warp.step calls per control step (Warp: mean over worlds until each settled / the "
          "batch's, which runs until its last world settled). JAX: unsettled = diverged.\n")
    print("| engine | worlds | control steps/s | ratio vs MuJoCo C | steps per control step (world mean / batch) "
          "| vs MuJoCo C, mm | vs JAX, mm | unsettled / rejected | warm-up s |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        st = f"({r['newton']:.1f} Newton iterations)" if "newton" in r else f"{r['steps_per_ctrl']:.1f}"
        if r["batch_steps_per_ctrl"] is not None:
            st += f" / {r['batch_steps_per_ctrl']:.1f}"
        warn = f", {r['warnings']} warnings" if r.get("warnings") else ""
        print(f"| {r['engine']} | {r['worlds']} | {r['ctrl_steps_per_s']:.3g} | {r['ratio']:.3g} | {st} | "
              f"{_fmt_diff(r['diff_c'])} | {_fmt_diff(r['diff_jax'])} | {r['unsettled']} / {r['rejected']}{warn} | "
              f"{r['warmup_s']:.1f} |")
    cg_rows = [r for r in rows if "warp_diff" in r]
    if cg_rows:
        print("\nWarp against MuJoCo C on the same (CG) model, median / max mm: "
              + ", ".join(f"{r['worlds']} worlds / iterations {r['engine'].split('=')[1].split()[0]}: "
                          f"{_fmt_diff(r['warp_diff'])}" for r in cg_rows))
    for n in args.worlds:
        ok = [r for r in rows if r["worlds"] == n and r["engine"].startswith("MJX-Warp") and r["diff_c"] is not None
              and r["diff_c"][0] <= 0.1 and r["diff_c"][1] == 0 and r["unsettled"] == 0 and r["finite"]]
        best = max(ok, key=lambda r: r["ctrl_steps_per_s"], default=None)
        print(f"{n} worlds: fastest Warp setting within 0.1 mm (median) of MuJoCo C, none on another branch, all "
              "settled: "
              + (f"{best['engine']}, {best['ctrl_steps_per_s']:.3g} control steps/s ({best['ratio']:.3g}x C)"
                 if best else "none"))


if __name__ == "__main__":
    main()
