"""Control step by control step, from the same starts: which way the bar buckles, for each engine setting.

The JAX control step is quasi-static (a path of equilibria, :func:`mjx_dlo.sim.move_tcp`); MuJoCo's is
dynamic (the gripper moves, then the bar settles). Where the bar is compressed past its buckling load,
both are right to end on either of two branches, and which one they pick depends on the path. This script
measures, on many control steps each run from the same start, how far each setting of each engine ends from
the reference, MuJoCo C's converged dynamics (h = 20 ms, settled below 1e-5 m/s):

1. the JAX engine runs the random walk of `benchmarks/sim.py` (``move_tcp_batch``, default options) and
   records the state before every control step;
2. MuJoCo's C engine runs each of those control steps again from the same state (``MujocoBackend.from_sim``,
   at rest, on all cores): the reference, and each candidate timestep (settled below 1e-4 m/s, as the speed
   benchmarks run it);
3. the JAX engine runs them again with each named set of options (``default``; ``converged``:
   :data:`sim.CONVERGED_PATH`, every intermediate equilibrium converged; ``substep-1.25cm``: one Newton
   iteration per intermediate sub-step of 1.25 cm, its two steps at the same pose; all three with the same
   Newton step and line search, :func:`mjx_dlo.sim.statics.newton_move`);
4. per control step and setting, the largest feature-point distance to the reference: within 1 mm is the
   same equilibrium, more than 1 cm apart the other branch.

    python -m benchmarks.branches                          # 128 environments x 6 control steps
    python -m benchmarks.branches --seed 1 --mujoco-timesteps 2.0 0.5
    python -m benchmarks.branches --options xtol_path=1e-3 chord=2      # also a row with these options

So the same yardstick judges both engines' cheaper settings: the speed benchmarks compare the JAX engine with
MuJoCo C at its fastest timestep whose same-branch control steps stay within 1 mm of the JAX equilibrium, and
this table says how often each of them leaves the reference's branch. The JAX Newton iterations are also
grouped by count (in the JSON): control steps that stay off the buckling points take 2-6, those that cross
one (a failed factorisation, then shifted steps) take more.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from benchmarks.common import DOWN, SETTLES, commands, settles

BINS = ((0, 6), (7, 12), (13, 100))


def run_jax(model, cmd: np.ndarray) -> tuple[dict, dict, float]:
    """The random walk ``cmd`` (steps, n_env, 3) in JAX: (start states, end states) of every control step,
    stacked (steps * n_env, ...), and the seconds the timed steps took (the first, compiling call excluded)."""
    import jax
    import jax.numpy as jnp

    from mjx_dlo import sim

    steps, n_env = cmd.shape[:2]
    quat = jnp.broadcast_to(jnp.asarray(DOWN), (n_env, 4))
    state = jax.vmap(lambda _: sim.init(model))(jnp.arange(n_env))
    move = jax.jit(lambda s, p, q: sim.move_tcp_batch(model, s, p, q))
    jax.block_until_ready(move(state, jnp.asarray(cmd[0]), quat))  # compile
    starts, ends, wall = [], [], 0.0
    for k in range(steps):
        starts.append(state)
        t0 = time.perf_counter()
        state = jax.block_until_ready(move(state, jnp.asarray(cmd[k]), quat))
        wall += time.perf_counter() - t0
        ends.append(state)
    stack = lambda ts: jax.tree.map(lambda *a: np.concatenate([np.asarray(x) for x in a]), *ts)  # noqa: E731
    return stack(starts), stack(ends), wall


def run_mujoco(model, starts, cmd: np.ndarray, timestep: float, settle_tol: float | None = None
               ) -> tuple[np.ndarray, dict]:
    """MuJoCo C from each recorded start, commands ``cmd`` (n, 3): feature points (n, 4, 3) m and a summary.
    ``settle_tol`` (m/s): the backend's own default when None."""
    import jax

    from mjx_dlo import sim

    ref = sim.MujocoBackend(model, timestep=timestep,
                            **({} if settle_tol is None else {"settle_tol": settle_tol}))
    n = len(cmd)
    init = [ref.from_sim(jax.tree.map(lambda a, i=i: a[i], starts)) for i in range(n)]
    t0 = time.perf_counter()
    out = ref.move_tcp_batch(init, cmd, np.broadcast_to(DOWN, (n, 4)))
    wall = time.perf_counter() - t0
    summary = {"mujoco_ctrl_steps_per_s": n / wall, "mujoco_mj_steps_mean": float(np.mean([s.steps for s in out])),
               "mujoco_unsettled": sum(not s.settled for s in out), "mujoco_rejected": sum(s.rejected for s in out),
               "mujoco_warnings": sum(s.warnings for s in out)}
    return np.stack([ref.features(s) for s in out]), summary


def compare(iterations: np.ndarray, dist: np.ndarray) -> dict:
    """Per iteration-count group: control steps, share of all Newton iterations, and the JAX-MuJoCo
    feature distance (median, share over 1 mm, share over 1 cm)."""
    out = {}
    for lo, hi in BINS:
        m = (iterations >= lo) & (iterations <= hi)
        if m.any():
            out[f"{lo}-{hi} iterations"] = {
                "control_steps": int(m.sum()), "share_of_iterations": float(iterations[m].sum() / iterations.sum()),
                "median_mm": float(np.median(dist[m]) * 1e3), "over_1mm": float(np.mean(dist[m] > 1e-3)),
                "over_1cm": float(np.mean(dist[m] > 1e-2))}
    return out


def parse_options(items: list[str]):
    """``KEY=VALUE`` strings -> the default ``sim.Options`` with those fields replaced, each value parsed as the
    type of its default (``true`` / ``false`` / ``1`` / ``0`` for the booleans)."""
    from mjx_dlo import sim

    defaults = sim.Options().asdict()
    bools = {"1": True, "true": True, "0": False, "false": False}
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or key not in defaults:
            raise SystemExit(f"--options takes KEY=VALUE with KEY one of {list(defaults)}, got {item!r}")
        kind = type(defaults[key])
        if kind is bool:
            if value.lower() not in bools:
                raise SystemExit(f"--options {key}: takes true or false, got {value!r}")
            out[key] = bools[value.lower()]
            continue
        try:
            out[key] = kind(value)
        except ValueError:
            raise SystemExit(f"--options {key}: not a {kind.__name__}: {value!r}") from None
    try:
        return sim.Options(**out)
    except ValueError as e:
        raise SystemExit(f"--options: {e}") from None


def distance(feats: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Largest feature-point distance per control step, (n,) m, between two (n, 4, 3) arrays of feature points."""
    return np.linalg.norm(feats - ref, axis=-1).max(axis=-1)


def summarise(d: np.ndarray) -> dict:
    """Per-control-step distances d (n,) m to the reference, summarised: within 1 mm is the same equilibrium,
    over 1 cm the other branch (the bar buckled the other way)."""
    same = d <= 1e-2
    return {"median_mm": float(np.median(d) * 1e3),
            "p90_same_branch_mm": float(np.percentile(d[same], 90) * 1e3) if same.any() else float("nan"),
            "over_1mm_same_branch": int(np.sum((d > 1e-3) & same)), "other_branch": int(np.sum(~same)),
            "control_steps": len(d)}


def table(res: dict) -> str:
    """The rows of :func:`main` as a Markdown table."""
    lines = ["| engine, setting | Newton iterations / mj_step per control step | median distance | "
             "90th percentile (same branch) | over 1 mm (same branch) | other branch | largest net force |",
             "|---|---|---|---|---|---|---|"]
    for name, r in res["rows"].items():
        work = f"{r['newton_iterations']:.2f}" if "newton_iterations" in r else f"{r['mj_steps']:.1f} mj_step"
        force = f"{r['max_residual_n']:.1e} N" if "max_residual_n" in r else ""
        lines.append(f"| {name} | {work} | {r['median_mm']:.4f} mm | {r['p90_same_branch_mm']:.4f} mm | "
                     f"{r['over_1mm_same_branch']} | {r['other_branch']} of {r['control_steps']} | {force} |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--envs", type=int, default=128, help="JAX environments (control steps per walk step)")
    ap.add_argument("--steps", type=int, default=6, help="control steps of the random walk")
    ap.add_argument("--seed", type=int, default=0, help="seed of the random walk (benchmarks.common.commands)")
    ap.add_argument("--settle", nargs="+", default=["default", "converged"], choices=SETTLES,
                    help="named sim.move_tcp_batch options to rerun each control step with")
    ap.add_argument("--options", nargs="*", default=[], metavar="KEY=VALUE",
                    help="also rerun with these sim.move_tcp_batch options (a row named 'custom')")
    ap.add_argument("--mujoco-timesteps", type=float, nargs="*", default=[2.0],
                    help="MuJoCo C timesteps to rerun each control step with, s (settled below 1e-4 m/s)")
    ap.add_argument("--mujoco-timestep", type=float, default=0.02, help="the reference's timestep, s")
    ap.add_argument("--settle-tol", type=float, default=1e-5, help="the reference settles below this, m/s")
    ap.add_argument("--json", help="write the results here as JSON")
    args = ap.parse_args()
    if args.envs < 1 or args.steps < 1:
        raise SystemExit("--envs and --steps must be positive")
    named = {name: settles()[name] for name in args.settle}
    if args.options:
        named["custom"] = parse_options(args.options)

    import jax
    import jax.numpy as jnp

    from mjx_dlo import sim
    from mjx_dlo.sim import scene

    model = sim.load()
    walk = commands(args.envs, args.steps, args.seed)
    cmd = walk.reshape(-1, 3)
    starts, _, _ = run_jax(model, walk)
    ref, ref_summary = run_mujoco(model, starts, cmd, args.mujoco_timestep, args.settle_tol)
    feature_points = jax.jit(jax.vmap(lambda x: scene.feature_points(model, x)))
    quat = jnp.broadcast_to(jnp.asarray(DOWN), (len(cmd), 4))
    rows, groups, first = {}, {}, None
    for name, opts in named.items():
        varied = model.replace(opt=opts)
        move = jax.jit(lambda s, p, q, m=varied: sim.move_tcp_batch(m, s, p, q))
        ends = jax.block_until_ready(move(starts, jnp.asarray(cmd), quat))
        ok = ~np.asarray(ends.rejected)
        feats = np.asarray(feature_points(ends.x))
        first = feats if first is None else first
        d = distance(feats, ref)
        it = np.asarray(ends.iterations)
        groups[name] = compare(it, d)
        rows[f"JAX {name}"] = {"options": opts.asdict(), "newton_iterations": float(it.mean()),
                               "rejected": int(np.sum(~ok)),
                               "max_residual_n": float(np.max(np.asarray(ends.residual)[ok])),
                               "other_branch_than_first_setting": summarise(distance(feats, first))["other_branch"],
                               **summarise(d)}
    for h in args.mujoco_timesteps:
        feats, mj = run_mujoco(model, starts, cmd, h, 1e-4)
        rows[f"MuJoCo C h={h:g} s"] = {"mj_steps": mj["mujoco_mj_steps_mean"], "unsettled": mj["mujoco_unsettled"],
                                       **summarise(distance(feats, ref))}
    res = {"control_steps": len(cmd), "seed": args.seed, "reference": {
        "timestep": args.mujoco_timestep, "settle_tol": args.settle_tol, **ref_summary},
        "rows": rows, "jax_by_iterations": groups}
    print(json.dumps(res, indent=1))
    print(f"\nAgainst MuJoCo C at h = {args.mujoco_timestep:g} s, settled below {args.settle_tol:g} m/s, from "
          f"the same {len(cmd)} starts:\n")
    print(table(res))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(res, f, indent=1)


if __name__ == "__main__":
    main()
