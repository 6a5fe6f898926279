r"""The JAX engine's ratio to MuJoCo C measured in alternating rounds, so that the machine's drift cancels.

``benchmarks.sim`` times MuJoCo C and each JAX batch size minutes apart. On a shared VM whose speed moves by up
to 2x within minutes, a ratio of two such rates can be off by as much (a table of it put 256 environments at
19.0x, with MuJoCo C timed in a slow spell, where these rounds gave 9.5-10.8x in the same hour:
``benchmarks/RESULTS.md``, "Alternating rounds"). Here one process runs both engines' random walks in
alternating rounds of a few seconds and computes a ratio per round from two rates measured next to each other.
MuJoCo C runs each candidate timestep every round, and the fastest of them that round sets the ratio (the
conservative choice for the JAX engine). Each round also reports the share of CPU time that the kernel counted
as stolen by the hypervisor (``steal`` in ``/proc/stat``).

    python -m benchmarks.ab                                   # 256 environments on 2 host devices, 2 s and 1 s
    python -m benchmarks.ab --batch 1024 --timesteps 2.0 --rounds 9
    python -m benchmarks.ab --settle default converged        # the JAX engine also with sim.CONVERGED_PATH
    python -m benchmarks.ab --mesh 3x33 --batch 64 --timesteps 0.5 --rounds 3   # another mesh of the bar
    python -m benchmarks.ab --mesh authors --attachment authors     # the authors' mesh and grasp
    python -m benchmarks.ab --mesh converged --batch 4 --devices 1 --chunk 4 --mujoco-envs 0 --rounds 3 \
        --steps 1                                                         # JAX alone, no ratio
    python -m benchmarks.ab --mesh converged --batch 4 --devices 1 --chunk 4 --mujoco-envs 2 --timesteps 2.0 \
        --mujoco-solver cg --rounds 3 --steps 1 --max-step 0.005          # steps up to 5 mm: MuJoCo C settles

With several ``--settle`` option sets (``benchmarks.common.settles``), each runs its own JAX walk, one after
the other within each round, and gets its own ratio. ``--mujoco-envs 0`` times the JAX engine alone (no ratio),
for a mesh on which MuJoCo C does not settle (the converged bar's: ``benchmarks.settle``, benchmarks/RESULTS.md).
``--max-step`` scales the walk's steps down (the same draws), for a walk that stays short of a fine bar's
buckling onset. ``--mujoco-solver cg`` steps MuJoCo C with conjugate gradient, whose arrays fit the 1 GB arena
whatever constraints are active (``mjx_dlo.sim.mujoco.SOLVERS``).
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

from benchmarks.common import (
    DOWN,
    MAX_STEP,
    SETTLES,
    check_mesh,
    commands,
    env_mesh,
    host_devices_flag,
    mesh_params,
    xla_flags_with_host_devices,
)

#: Control steps per engine and round (a few seconds each on 2 cores).
STEPS_PER_ROUND = 3


def cpu_times() -> np.ndarray:
    """The machine's aggregate CPU times from ``/proc/stat`` (user, nice, system, idle, iowait, irq, softirq,
    steal), clock ticks; zeros where the file does not exist."""
    try:
        with open("/proc/stat") as f:
            return np.array(f.readline().split()[1:9], dtype=float)
    except OSError:
        return np.zeros(8)


def steal_share(before: np.ndarray, after: np.ndarray) -> float:
    """Fraction of CPU time the hypervisor took between two :func:`cpu_times` readings (nan without data)."""
    d = after - before
    return float(d[7] / d.sum()) if d.sum() > 0 else float("nan")


def interleaved(batch: int, steps: int, devices: int, chunk: int, timesteps: list[float], rounds: int,
                mujoco_envs: int, threads: int, settle: tuple[str, ...] = ("default",), mesh: str = "2x17",
                attachment: str = "top", mujoco_solver: str = "newton", max_step: float = MAX_STEP) -> dict:
    """Alternate MuJoCo C (each of ``timesteps``, ``mujoco_envs`` environments on ``threads`` threads) and the
    JAX engine (``sim.move_tcp_batch``, ``batch`` environments over ``devices`` host devices, once per named
    option set in ``settle``) for ``rounds`` rounds of ``steps`` control steps each, every engine continuing its
    own random walk (``benchmarks.common.commands``) from round to round.

    Returns a dict: per round, the control steps/s of every engine, the ratio of each JAX option set (over the
    fastest MuJoCo C timestep of that round), its mean Newton iterations and the steal share; and per option
    set the median, smallest and largest ratio. ``mesh``: the bar's mesh, ``NxL`` (N nodes along each side of
    the section, L layers; :func:`benchmarks.common.mesh_params`) or a mesh name, and ``attachment`` how the gripper
    holds it (``mjx_dlo.sim.scene.ATTACHMENTS``), the same for both engines; ``mujoco_solver`` MuJoCo C's
    constraint solver (``mjx_dlo.sim.mujoco.SOLVERS``), ``max_step`` the walk's largest step per axis (m). The
    process must have been started with ``devices`` host devices (``XLA_FLAGS``, see :func:`main`)."""
    import jax
    import jax.numpy as jnp

    from benchmarks.common import settles
    from mjx_dlo import sim

    if len(jax.devices()) < devices:
        raise SystemExit(f"{devices} host devices asked for, JAX has {len(jax.devices())}: set XLA_FLAGS="
                         f"{host_devices_flag(devices)} before JAX starts")
    model = sim.load(**mesh_params(mesh), attachment=attachment)
    dmesh, put = env_mesh(devices)
    walk = commands(batch, rounds * steps + 1, max_step=max_step)
    quat = put(jnp.broadcast_to(jnp.asarray(DOWN), (batch, 4)))
    moves, states, compile_s = {}, {}, {}
    for name in settle:
        m = model.replace(opt=settles()[name])
        moves[name] = jax.jit(lambda s, p, q, m=m: sim.move_tcp_batch(m, s, p, q, chunk=chunk, mesh=dmesh))
        state = put(jax.vmap(lambda _: sim.init(model))(jnp.arange(batch)))
        t0 = time.perf_counter()
        states[name] = jax.block_until_ready(moves[name](state, put(walk[0]), quat))  # compiles; untimed
        compile_s[name] = time.perf_counter() - t0

    refs = {h: sim.MujocoBackend(model, timestep=h, threads=threads, solver=mujoco_solver)
            for h in timesteps} if mujoco_envs else {}
    mj_walk = commands(mujoco_envs, rounds * steps + 1, max_step=max_step)
    mj_quat = np.broadcast_to(DOWN, (mujoco_envs, 4))
    mj_states = {}
    for h, ref in refs.items():  # the untimed first step (compiles the IK of the backend)
        mj_states[h] = ref.move_tcp_batch([ref.init() for _ in range(mujoco_envs)], mj_walk[0], mj_quat)

    out = []
    for r in range(rounds):
        ks = range(1 + r * steps, 1 + (r + 1) * steps)
        c0 = cpu_times()
        rates, warnings = {}, {}
        for h, ref in refs.items():
            warnings[f"h={h:g} s"] = 0
            t0 = time.perf_counter()
            for k in ks:
                mj_states[h] = ref.move_tcp_batch(mj_states[h], mj_walk[k], mj_quat)
                warnings[f"h={h:g} s"] += sum(st.warnings for st in mj_states[h])
            rates[f"mujoco C h={h:g} s"] = mujoco_envs * steps / (time.perf_counter() - t0)
        best = max(rates.values(), default=float("nan"))
        row = {"round": r + 1, **rates, "mj_warnings": warnings}
        for name, move in moves.items():
            iters = []
            t0 = time.perf_counter()
            for k in ks:
                states[name] = jax.block_until_ready(move(states[name], put(walk[k]), quat))
                iters.append(float(np.mean(states[name].iterations)))
            rate = batch * steps / (time.perf_counter() - t0)
            row[f"jax {name}"] = {"rate": rate, "ratio": rate / best, "newton_iters_mean": float(np.mean(iters))}
        row["steal"] = steal_share(c0, cpu_times())
        print(json.dumps(row), flush=True)
        out.append(row)
    summary = {}
    for name in settle:
        ratios = np.array([row[f"jax {name}"]["ratio"] for row in out])
        summary[name] = {"ratio_median": float(np.median(ratios)), "ratio_min": float(ratios.min()),
                         "ratio_max": float(ratios.max())}
    return {"mesh": mesh, "attachment": attachment, "mujoco_solver": mujoco_solver, "max_step": max_step,
            "batch": batch, "devices": devices, "chunk": chunk,
            "steps_per_round": steps, "mujoco_envs": mujoco_envs, "threads": threads, "compile_s": compile_s,
            "rounds": out,
            "settle": {name: settles()[name].changes() for name in settle}, "ratios": summary}


def _rate(rate: float) -> str:
    """A rate in control steps/s for the table: one decimal from 10 up, three significant digits below."""
    return f"{rate:.1f}" if rate >= 10 else f"{rate:.3g}"


def table(res: dict) -> str:
    """The rounds of :func:`interleaved` as a Markdown table, with the median ratio."""
    engines = [k for k in res["rounds"][0] if k.startswith("mujoco")]
    names = list(res["ratios"])
    head = " | ".join(engines + [f"JAX {n}, {res['batch']} envs, {res['devices']} devices | ratio | Newton iterations"
                                 for n in names])
    lines = [f"| round | {head} | steal |", "|---" * (len(engines) + 3 * len(names) + 2) + "|"]
    for row in res["rounds"]:
        cells = [_rate(row[e]) for e in engines]
        for n in names:
            j = row[f"jax {n}"]
            ratio = "-" if np.isnan(j["ratio"]) else f"{j['ratio']:.1f}"
            cells += [_rate(j["rate"]), ratio, f"{j['newton_iters_mean']:.2f}"]
        lines.append(f"| {row['round']} | {' | '.join(cells)} | {100 * row['steal']:.0f}% |")
    lines.append("")
    warned = {h: sum(row["mj_warnings"][h] for row in res["rounds"]) for h in res["rounds"][0]["mj_warnings"]}
    if any(warned.values()):
        lines.append(f"MuJoCo C warnings over the timed rounds (MjState.warnings, all environments): {warned}")
    walk = f"walk steps up to {100 * res.get('max_step', MAX_STEP):g} cm per axis"
    for n, r in res["ratios"].items():
        if not engines:
            rates = [row[f"jax {n}"]["rate"] for row in res["rounds"]]
            lines.append(f"JAX {n} alone on the {res['mesh']} mesh ({res['attachment']} attachment): median "
                         f"{np.median(rates):.3g} control steps/s over {len(rates)} rounds (no MuJoCo C), {walk}")
            continue
        lines.append(f"JAX {n} ({dict(res['settle'][n]) or 'the defaults'}) vs MuJoCo C ({res['mujoco_solver']} "
                     f"solver) on the {res['mesh']} mesh ({res['attachment']} attachment), per round: median "
                     f"{r['ratio_median']:.1f}x (range {r['ratio_min']:.1f}-{r['ratio_max']:.1f}x over "
                     f"{len(res['rounds'])} rounds), {walk}")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batch", type=int, default=256, help="JAX environments")
    ap.add_argument("--devices", type=int, default=2, help="host devices the JAX batch is split over")
    ap.add_argument("--chunk", type=int, default=64, help="sim.move_tcp_batch's chunk")
    ap.add_argument("--timesteps", type=float, nargs="+", default=[2.0, 1.0],
                    help="MuJoCo C timesteps, s (the fastest of them in each round sets its ratio)")
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--steps", type=int, default=STEPS_PER_ROUND, help="control steps per engine and round")
    ap.add_argument("--mujoco-envs", type=int, default=16, help="MuJoCo C environments (0: the JAX engine alone)")
    ap.add_argument("--settle", nargs="+", default=["default"], choices=SETTLES,
                    help="named option sets of the JAX engine (benchmarks.common.settles), each with its ratio")
    ap.add_argument("--mesh", default="2x17", type=check_mesh,
                    help="the bar's mesh for both engines, NxL: N nodes along each side of the section, L layers "
                         "(default 2x17, the paper's), or a mesh name (paper, fine, authors, ...)")
    ap.add_argument("--attachment", default="top",
                    help="how the gripper holds the bar: top (default) or authors (mjx_dlo.sim.scene.ATTACHMENTS)")
    ap.add_argument("--mujoco-solver", default="newton",
                    help="MuJoCo C's constraint solver: newton (default) or cg (the converged bar's)")
    ap.add_argument("--max-step", type=float, default=MAX_STEP,
                    help="the walk's largest step per axis, m (default 0.045, the position agent's largest action)")
    ap.add_argument("--json", help="write the result here as JSON")
    args = ap.parse_args()
    if min(args.rounds, args.steps, args.batch, args.devices, args.max_step) <= 0 or args.mujoco_envs < 0:
        raise SystemExit("--rounds, --steps, --batch, --devices and --max-step must be positive, --mujoco-envs at "
                         "least 0")
    if args.batch % args.devices:
        raise SystemExit(f"--batch {args.batch} does not split evenly over {args.devices} devices")
    if args.devices > 1:  # before JAX starts: one host device per thread
        os.environ["XLA_FLAGS"] = xla_flags_with_host_devices(args.devices)
    from mjx_dlo.sim.mujoco import SOLVERS  # after XLA_FLAGS: it starts JAX

    if args.mujoco_solver not in SOLVERS:
        raise SystemExit(f"--mujoco-solver {args.mujoco_solver!r}: one of {', '.join(SOLVERS)}")
    res = interleaved(args.batch, args.steps, args.devices, args.chunk, args.timesteps, args.rounds,
                      args.mujoco_envs, os.cpu_count() or 1, tuple(args.settle), args.mesh, args.attachment,
                      args.mujoco_solver, args.max_step)
    print(table(res))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(res, f, indent=1)


if __name__ == "__main__":
    main()
