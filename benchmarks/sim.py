"""Control steps per second: the JAX flex engine (jit + vmap) against MuJoCo's C engine, side by side.

A control step is the paper's: one TCP move of up to 4.5 cm per axis (inside the zeta = 0 pose box, gripper
pointing down) followed by settling the bar. Both engines run the same random command sequence; MuJoCo's C
engine runs one environment per thread on all cores, settling until the fastest vertex is below 1e-4 m/s, at the
fastest timestep of a sweep (0.02 to 10 s) that settles to the JAX equilibrium. To judge that, MuJoCo reruns
each control step of a JAX walk from the same start: the median distance of the feature points must be at most
0.1 mm, and the 90th percentile over the control steps on the same branch at most 1 mm (the control steps on the
other branch, over 1 cm apart, are counted). MuJoCo runs that setting again after the JAX rows, and the faster
of its two runs sets the table's ratios. The machine's speed drifts by up to 2x within minutes, so the headline
ratio (256 environments) is measured once more by ``benchmarks.ab``: both engines in one process, in alternating
rounds of a few seconds, a ratio per round. The packed rows on several devices, and the rounds, also run the
JAX engine with ``sim.CONVERGED_PATH`` (every intermediate equilibrium converged; ``--no-converged`` skips
them). Also reported: compile time, Newton iterations, peak memory (in a subprocess per batch size), and a
profile of one Newton iteration (one chunk of bent bars on one core, as each host device runs it).

    python -m benchmarks.sim --devices 2          # the full table (about 15 minutes on 2 cores)
    python -m benchmarks.sim --batches 1 64 --steps 3 --mujoco-envs 4     # quick look
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time

import numpy as np

from benchmarks.common import DOWN, commands, env_mesh, xla_flags_with_host_devices


def bench_jax(batch: int, steps: int, devices: int = 1, chunk: int = 0, chord: int = -1, settle: str = "default"
              ) -> dict:
    """One JAX row of the table: ``steps`` timed control steps of ``batch`` environments (``chunk`` 0: plain
    ``vmap``; else ``move_tcp_batch`` over ``devices`` host devices) with the named option set ``settle``
    (``benchmarks.common.settles``) and, when ``chord`` >= 0, that ``chord``."""
    import jax
    import jax.numpy as jnp

    from benchmarks.common import settles
    from mjx_dlo import sim

    opts = settles()[settle]
    model = sim.load(opt=opts if chord < 0 else opts.replace(chord=chord))
    cmd = commands(batch, steps + 1)
    mesh, put = env_mesh(devices)
    quat = put(jnp.broadcast_to(jnp.asarray(DOWN), (batch, 4)))
    state = put(jax.vmap(lambda _: sim.init(model))(jnp.arange(batch)))
    if chunk:
        move = lambda s, p, q: sim.move_tcp_batch(model, s, p, q, chunk=chunk, mesh=mesh)  # noqa: E731
    else:
        move = jax.vmap(lambda s, p, q: sim.move_tcp(model, s, p, q))
    move = jax.jit(move)
    t0 = time.perf_counter()
    state = move(state, put(cmd[0]), quat)
    jax.block_until_ready(state)
    compile_s = time.perf_counter() - t0
    iters, rejected, diverged = [], 0, 0
    t0 = time.perf_counter()
    for k in range(1, steps + 1):
        state = move(state, put(cmd[k]), quat)
        jax.block_until_ready(state)
        iters.append(np.asarray(state.iterations))
        rejected += int(np.sum(state.rejected))
        diverged += int(np.sum(state.diverged))
    wall = time.perf_counter() - t0
    it = np.stack(iters)
    return {
        "engine": ("jax vmap" if not chunk else f"jax move_tcp_batch(chunk={chunk})")
        + ("" if devices == 1 else f" x{devices} devices") + ("" if chord < 0 else f" chord={chord}")
        + ("" if settle == "default" else f", {settle}"),
        "batch": batch,
        "ctrl_steps_per_s": batch * steps / wall,
        "compile_s": compile_s,
        "newton_iters_mean": float(it.mean()),
        "newton_iters_batch_max_mean": float(it.max(axis=1).mean()),
        "rejected": rejected,
        "diverged": diverged,
        "peak_rss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6,
        "features": np.asarray(jax.vmap(lambda s: sim.features(model, s))(state)).tolist(),
    }


def bench_mujoco(n_env: int, steps: int, timestep: float, threads: int) -> dict:
    """MuJoCo C on its own random walk (``n_env`` environments, one untimed warm-up control step, then
    ``steps`` timed ones): control steps per second, mj_steps per control step, warnings."""
    import jax.numpy as jnp

    from mjx_dlo import sim

    model = sim.load()
    ref = sim.MujocoBackend(model, timestep=timestep, threads=threads)
    cmd = commands(n_env, steps + 1)
    quat = np.broadcast_to(DOWN, (n_env, 4))
    states = [ref.init() for _ in range(n_env)]
    states = ref.move_tcp_batch(states, cmd[0], quat)  # warm-up: compiles the (JAX) IK
    nsteps, warn = [], 0
    t0 = time.perf_counter()
    for k in range(1, steps + 1):
        states = ref.move_tcp_batch(states, cmd[k], quat)
        nsteps += [s.steps for s in states]
        warn += sum(s.warnings for s in states)
    wall = time.perf_counter() - t0
    del jnp
    return {
        "engine": f"mujoco C ({threads} threads, h={timestep:g} s)",
        "timestep_s": timestep,
        "batch": n_env,
        "ctrl_steps_per_s": n_env * steps / wall,
        "mj_steps_per_ctrl": float(np.mean(nsteps)),
        "warnings": warn,
        "unsettled": sum(not s.settled for s in states),
    }


def same_start_distances(check_envs: int, steps: int, timesteps: list[float]) -> dict:
    """Per MuJoCo timestep, how far MuJoCo C's settled feature points are from the JAX equilibrium when both
    run the same control step from the same start: the JAX engine runs the random walk (``check_envs``
    environments, ``steps + 1`` control steps) and records the state before each; MuJoCo C reruns each of
    those control steps from that state, at rest (``benchmarks.branches``). Returns {timestep: (n,) largest
    feature-point distance per control step, m}.

    Comparing the ends of two separate walks instead lets differences of one step carry into the next and,
    with few environments, hides them in the median: a 50 s timestep passed that way (16 walks, median
    0.06 mm), while from the same starts the 90th percentile of its control steps on the same branch was 4.7 mm
    (``benchmarks/RESULTS.md``, "MuJoCo C's timestep")."""
    import jax

    from benchmarks.branches import distance, run_jax, run_mujoco
    from mjx_dlo import sim
    from mjx_dlo.sim import scene

    model = sim.load()
    walk = commands(check_envs, steps + 1)
    starts, ends, _ = run_jax(model, walk)
    feats = np.asarray(jax.vmap(lambda x: scene.feature_points(model, x))(ends.x))
    out = {}
    for h in timesteps:
        mj_feats, _ = run_mujoco(model, starts, walk.reshape(-1, 3), h)
        out[h] = distance(feats, mj_feats)
    return out


def profile(batch: int = 64, calls: int = 40) -> list[tuple[str, float]]:
    """Microseconds per environment of each part of one Newton iteration, as ``move_tcp_batch`` runs it: one
    factorisation (``newton_factor``) and 1 + ``chord`` steps with it (``newton_move``; ``newton_step`` with
    the control step's default ``chord`` times them together, all at one pose), on one chunk of ``batch``
    environments on one core (the worker pins itself before JAX starts, as each host device
    runs on one thread), median of ``calls`` calls.

    The inputs are bent bars at equilibrium after one random control step, with the gripper then moved by
    2 mm: there the exact Hessian is positive definite, as on the common path. (Bars perturbed by random noise
    are mostly indefinite, and LAPACK's Cholesky stops at the first negative pivot, which makes the
    factorisation look cheaper than it is: ``benchmarks/RESULTS.md``, "Block Cholesky and block solve".)"""
    import jax
    import jax.numpy as jnp

    from mjx_dlo import sim

    try:
        from mjx_dlo.sim import flex, robot, statics
    except ImportError:  # a tree of the flat layout (benchmarks.revisions --kernels): the statics are in mjx_dlo.flex
        from mjx_dlo import flex, robot

        statics = flex

    model = sim.load()
    fm = model.flex
    quat = jnp.broadcast_to(jnp.asarray(DOWN), (batch, 4))
    state = jax.vmap(lambda _: sim.init(model))(jnp.arange(batch))
    state = jax.jit(jax.vmap(lambda s, p, q: sim.move_tcp(model, s, p, q)))(
        state, jnp.asarray(commands(batch, 1)[0]), quat)
    x = state.x
    held = x[:, fm.held] + 0.002
    blocks = jax.jit(jax.vmap(lambda x: flex.hessian_blocks(fm, x, 1.0)))(x)
    fac = jax.jit(jax.vmap(flex.block_cholesky))(*blocks)
    chord = model.opt.chord  # the default control step's
    rhs = x[:, fm.free].reshape(batch, fm.n_free_layers, fm.block)
    p = jnp.asarray(commands(batch, 2)[1])
    parts = [
        ("elastic force", jax.vmap(lambda x: flex.elastic_force(fm, x)), (x,)),
        ("energy", jax.vmap(lambda x: flex.energy(fm, x)), (x,)),
        ("Hessian blocks", jax.vmap(lambda x: flex.hessian_blocks(fm, x, 1.0)), (x,)),
        ("block Cholesky", jax.vmap(flex.block_cholesky), blocks),
        ("block solve", jax.vmap(flex.block_solve), (fac, rhs)),
        ("newton_factor (H + Cholesky)", jax.vmap(lambda x: statics.newton_factor(fm, x, jnp.zeros(()))), (x,)),
        ("newton_move (one step)", jax.vmap(lambda f, x: statics.newton_move(fm, f, x, jnp.zeros(()))), (fac, x)),
        (f"newton_step, chord={chord}", jax.vmap(lambda x, h: statics.newton_step(fm, x, h, jnp.zeros(()), chord)),
         (x, held)),
        ("IK (once per control step)", jax.vmap(lambda q, p, r: robot.ik(model.arm, q, p, r).q), (state.q, p, quat)),
    ]
    out = []
    for name, fn, args in parts:
        fn = jax.jit(fn)
        jax.block_until_ready(fn(*args))
        times = []
        for _ in range(calls):
            t0 = time.perf_counter()
            jax.block_until_ready(fn(*args))
            times.append(time.perf_counter() - t0)
        out.append((name, float(np.median(times)) / batch * 1e6))
    return out


def _subprocess(args: list[str], env: dict | None = None) -> dict:
    cmd = [sys.executable, "-m", "benchmarks.sim", "--worker", *args]
    res = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, **(env or {})}, check=False)
    if res.returncode != 0:
        raise RuntimeError(f"worker {args} failed:\n{res.stderr[-3000:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 64, 256, 1024])
    ap.add_argument("--steps", type=int, default=5, help="timed control steps per batch size")
    ap.add_argument("--mujoco-envs", type=int, default=16, help="environments for MuJoCo C")
    ap.add_argument("--timesteps", type=float, nargs="+", default=[0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0])
    ap.add_argument("--check-envs", type=int, default=32,
                    help="environments of the walk whose control steps MuJoCo C reruns to judge its timesteps")
    ap.add_argument("--devices", type=int, default=1,
                    help="also run move_tcp_batch split over N host devices (one thread each)")
    ap.add_argument("--chunk", type=int, default=64, help="also run sim.move_tcp_batch with this chunk size")
    ap.add_argument("--chords", type=int, nargs="*", default=[],
                    help="also run move_tcp_batch with these chord values (Newton steps per factorisation - 1)")
    ap.add_argument("--no-converged", dest="converged", action="store_false",
                    help="skip the rows (and the alternating rounds) of the JAX engine with sim.CONVERGED_PATH")
    ap.add_argument("--ab-batch", type=int, default=256,
                    help="JAX environments of the alternating-rounds ratio (benchmarks.ab; 0 to skip)")
    ap.add_argument("--ab-rounds", type=int, default=7, help="rounds of the alternating-rounds ratio")
    ap.add_argument("--worker", nargs="+", help=argparse.SUPPRESS)
    ap.add_argument("--json", help="write the results here as JSON")
    args = ap.parse_args()

    if args.worker:  # a fresh process per measurement: clean peak-memory numbers
        kind, *rest = args.worker
        if kind == "jax":
            out = bench_jax(*(int(r) for r in rest[:5]), *rest[5:])
        elif kind == "ab":
            from benchmarks.ab import STEPS_PER_ROUND, interleaved

            batch, rounds, devices, chunk, mujoco_envs, settle, *hs = rest
            out = interleaved(int(batch), STEPS_PER_ROUND, int(devices), int(chunk), [float(h) for h in hs],
                              int(rounds), int(mujoco_envs), os.cpu_count() or 1, tuple(settle.split(",")))
        else:
            if hasattr(os, "sched_setaffinity"):  # one core, before JAX starts its threads
                os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
            out = {"profile": profile(int(rest[0]))}
        print(json.dumps(out))
        return

    threads = os.cpu_count() or 1
    print(f"# benchmarks/sim.py  {time.strftime('%Y-%m-%d')}  {platform.processor() or platform.machine()}, "
          f"{threads} cores, python {platform.python_version()}")
    rows = []

    # MuJoCo C: the fastest timestep that settles to the JAX equilibrium, judged control step by control step
    # from the same starts (the rule below); its speed from its own walk.
    from benchmarks.branches import summarise

    dist = same_start_distances(args.check_envs, args.steps, args.timesteps)
    best, sweep = None, []
    for h in args.timesteps:
        row = bench_mujoco(args.mujoco_envs, args.steps, h, threads)
        sm = summarise(dist[h])
        row["same_start"] = {"control_steps": sm["control_steps"], "median_mm": sm["median_mm"],
                             "p90_mm": sm["p90_same_branch_mm"], "over_1mm": sm["over_1mm_same_branch"],
                             "same_branch": sm["control_steps"] - sm["other_branch"],
                             "other_branch": sm["other_branch"]}
        print(json.dumps(row), flush=True)
        sweep.append(row)
        # The same settled shape: a median within 0.1 mm, and 90% of the control steps that stay on the same
        # branch within 1 mm (the tolerance of tests/test_sim.py's statics). Past that, the velocity stop
        # (1e-4 m/s, a displacement of 1e-4 h per step) leaves the bar visibly short of its equilibrium.
        row["fits"] = (row["same_start"]["median_mm"] <= 0.1 and row["same_start"]["p90_mm"] <= 1.0
                       and row["warnings"] == 0)
        if row["fits"] and (best is None or row["ctrl_steps_per_s"] > best["ctrl_steps_per_s"]):
            best = row
    if best is None:
        raise SystemExit("no MuJoCo timestep settled to the JAX equilibrium (median 0.1 mm, p90 1 mm; same starts)")
    rows.append(best)

    for b in args.batches:
        configs = [(1, 0, None)]
        if args.chunk and b > args.chunk:
            configs.append((1, args.chunk, None))
            configs += [(1, args.chunk, None, c) for c in args.chords]
        if args.devices > 1 and b % args.devices == 0:  # packed, each device settling its own share
            env = {"XLA_FLAGS": xla_flags_with_host_devices(args.devices)}
            configs.append((args.devices, args.chunk, env))
            if args.converged and b > 1:  # the same with sim.CONVERGED_PATH (the reference path)
                configs.append((args.devices, args.chunk, env, -1, "converged"))
        reference = None  # the default run's final feature points, (b, 4, 3) m
        for devices, chunk, env, *chord in configs:
            row = _subprocess(["jax", str(b), str(args.steps), str(devices), str(chunk), *map(str, chord)], env)
            feats = np.asarray(row.pop("features"))
            if not chord:
                reference = feats
            else:  # buckled to the other side than the default run (final features > 1 cm apart)
                row["envs_on_another_branch"] = int(np.sum(np.abs(feats - reference).max(axis=(1, 2)) > 0.01))
            row["ratio_vs_mujoco"] = row["ctrl_steps_per_s"] / best["ctrl_steps_per_s"]
            print(json.dumps(row), flush=True)
            rows.append(row)
    # The machine's speed drifts: MuJoCo C runs again after the JAX rows, and the faster of its two runs sets
    # every ratio (the conservative choice for the JAX engine).
    again = bench_mujoco(args.mujoco_envs, args.steps, best["timestep_s"], threads)
    best["ctrl_steps_per_s_runs"] = [best["ctrl_steps_per_s"], again["ctrl_steps_per_s"]]
    best["ctrl_steps_per_s"] = max(best["ctrl_steps_per_s_runs"])
    print(f"MuJoCo C again at h={best['timestep_s']:g} s: {again['ctrl_steps_per_s']:.1f} control steps/s "
          f"(first run {best['ctrl_steps_per_s_runs'][0]:.1f}); ratios use the faster", flush=True)
    for r in rows[1:]:
        r["ratio_vs_mujoco"] = r["ctrl_steps_per_s"] / best["ctrl_steps_per_s"]
    try:
        import mujoco_warp  # noqa: F401

        print("MJX-Warp is installed: its control step is measured by `python -m benchmarks.warp`.")
    except ImportError:
        print('MJX-Warp not installed: `pip install -e ".[warp]"`, then `python -m benchmarks.warp`.')

    ab = None
    if args.ab_rounds and args.ab_batch:
        # The headline ratio once more, from rates measured next to each other (benchmarks.ab): the chosen
        # timestep and the two qualifying ones with the fewest mj_steps per control step, the fastest of them
        # in each round setting that round's ratio.
        fit = sorted((r for r in sweep if r["fits"]), key=lambda r: r["mj_steps_per_ctrl"])
        hs = sorted({best["timestep_s"], *(r["timestep_s"] for r in fit[:2])}, reverse=True)
        env = {"XLA_FLAGS": xla_flags_with_host_devices(args.devices)} if args.devices > 1 else None
        ab = _subprocess(["ab", *map(str, [args.ab_batch, args.ab_rounds, args.devices, args.chunk or 64,
                                           args.mujoco_envs, "default,converged" if args.converged else "default",
                                           *hs])], env)
    prof_chunk = args.chunk or 64
    prof = _subprocess(["profile", str(prof_chunk)])["profile"]
    print("\n| MuJoCo C timestep | control steps/s | mj_step per control step | same starts: median / p90 distance "
          "to JAX | over 1 mm (same branch) | other branch |")
    print("|---|---|---|---|---|---|")
    for r in sweep:
        d = r["same_start"]
        print(f"| {'**' if r is best else ''}{r['timestep_s']:g} s{'** (chosen)' if r is best else ''} | "
              f"{r['ctrl_steps_per_s']:.1f} | {r['mj_steps_per_ctrl']:.1f} | {d['median_mm']:.3f} / "
              f"{d['p90_mm']:.2f} mm | {d['over_1mm']} of {d['same_branch']} | {d['other_branch']} of "
              f"{d['control_steps']} |")
    print("\n| engine | envs | control steps/s | ratio vs MuJoCo C | Newton iters (mean / batch max) | peak RSS |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        if r["engine"].startswith("mujoco"):
            print(f"| {r['engine']} | {r['batch']} | {r['ctrl_steps_per_s']:.1f} | 1.0 | "
                  f"{r['mj_steps_per_ctrl']:.1f} mj_step per control step | |")
        else:
            print(f"| {r['engine']} | {r['batch']} | {r['ctrl_steps_per_s']:.1f} | {r['ratio_vs_mujoco']:.1f} | "
                  f"{r['newton_iters_mean']:.1f} / {r['newton_iters_batch_max_mean']:.1f} | "
                  f"{r['peak_rss_gb']:.2f} GB |")
    if ab is not None:
        from benchmarks.ab import table

        print(f"\nMuJoCo C and the JAX engine at {ab['batch']} environments in alternating rounds "
              f"({ab['steps_per_round']} control steps each; benchmarks.ab), control steps/s:\n")
        print(table(ab))
    print(f"\nOne Newton iteration on one core, a chunk of {prof_chunk} bent bars, microseconds per environment:")
    for name, us in prof:
        print(f"  {name:28s} {us:8.1f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"rows": rows, "mujoco_sweep": sweep, "interleaved": ab, "profile": prof}, f, indent=1)


if __name__ == "__main__":
    main()
