"""Control step by control step, JAX against MuJoCo C: Newton iterations and which way the bar buckles.

The JAX control step is quasi-static (a path of equilibria, :func:`mjx_dlo.sim.move_tcp`); MuJoCo's is
dynamic (the gripper moves, then the bar settles). Where the bar is compressed past its buckling load,
both are right to end on either of two branches, and which one they pick depends on the path. This script
measures how often they differ, on many control steps, each from the same start:

1. the JAX engine runs the random walk of `benchmarks/sim.py` (``move_tcp_batch``) and records the state
   before every control step;
2. MuJoCo's C engine runs each of those control steps again from the same state (``MujocoBackend.from_sim``,
   at rest), on all cores;
3. the feature points of the two are compared per control step: within 1 mm is the same equilibrium,
   more than 1 cm apart is the other branch.

    python -m benchmarks.branches                          # 128 environments x 6 control steps
    python -m benchmarks.branches --xtol-path 1e-3         # the same with looser intermediate equilibria

The Newton iterations are grouped by count: control steps that stay off the buckling points take 2-6,
those that cross one (a failed factorisation, then shifted steps) take more.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from benchmarks.sim import DOWN, commands

BINS = ((0, 6), (7, 12), (13, 100))


def run_jax(model, cmd: np.ndarray, **settle) -> tuple[dict, dict, float]:
    """The random walk ``cmd`` (steps, n_env, 3) in JAX: (start states, end states) of every control step,
    stacked (steps * n_env, ...), and the seconds the timed steps took (the first, compiling call excluded)."""
    import jax
    import jax.numpy as jnp

    from mjx_dlo import sim

    steps, n_env = cmd.shape[:2]
    quat = jnp.broadcast_to(jnp.asarray(DOWN), (n_env, 4))
    state = jax.vmap(lambda _: sim.init(model))(jnp.arange(n_env))
    move = jax.jit(lambda s, p, q: sim.move_tcp_batch(model, s, p, q, **settle))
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--envs", type=int, default=128, help="JAX environments (control steps per walk step)")
    ap.add_argument("--steps", type=int, default=6, help="control steps of the random walk")
    ap.add_argument("--xtol-path", type=float, default=None, help="move_tcp_batch's xtol_path (default: its own)")
    ap.add_argument("--chord", type=int, default=None, help="move_tcp_batch's chord (default: its own)")
    ap.add_argument("--mujoco-timestep", type=float, default=0.02, help="MuJoCo's timestep, s")
    ap.add_argument("--settle-tol", type=float, default=1e-5, help="MuJoCo settles below this vertex speed, m/s")
    ap.add_argument("--json", help="write the results here as JSON")
    args = ap.parse_args()

    import jax

    from mjx_dlo import scene, sim

    settle = {k: v for k, v in (("xtol_path", args.xtol_path), ("chord", args.chord)) if v is not None}
    model = sim.load()
    walk = commands(args.envs, args.steps)
    starts, ends, wall = run_jax(model, walk, **settle)
    cmd = walk.reshape(-1, 3)
    mj_feats, mj = run_mujoco(model, starts, cmd, args.mujoco_timestep, args.settle_tol)
    feats = np.asarray(jax.vmap(lambda x: scene.feature_points(model, x))(ends.x))
    dist = np.linalg.norm(feats - mj_feats, axis=-1).max(axis=-1)
    it = np.asarray(ends.iterations)
    res = {
        "control_steps": len(cmd), "settle_options": settle, "mujoco_timestep": args.mujoco_timestep,
        "settle_tol": args.settle_tol, "jax_ctrl_steps_per_s": len(cmd) / wall,
        "jax_rejected": int(np.sum(ends.rejected)),
        "newton_iterations": {"mean": float(it.mean()), "p90": float(np.percentile(it, 90)), "max": int(it.max())},
        **mj,
        "distance_to_mujoco": {"median_mm": float(np.median(dist) * 1e3), "over_1mm": int(np.sum(dist > 1e-3)),
                               "over_1cm": int(np.sum(dist > 1e-2))},
        "by_iterations": compare(it, dist),
    }
    print(json.dumps(res, indent=1))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(res, f, indent=1)


if __name__ == "__main__":
    main()
