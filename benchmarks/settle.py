"""MuJoCo C's settle, mj_step by mj_step: the fastest bar vertex's speed after each step of the first control step
of the speed benchmarks' random walk (``benchmarks.common.commands``), per timestep and environment.

``sim.MujocoBackend`` ends a control step when the fastest vertex is slower than ``settle_tol`` (1e-4 m/s); this
shows whether and how fast a mesh gets there. Examples::

    python -m benchmarks.settle --mesh converged --timesteps 2.0 0.5 --solver cg   # the converged bar
    python -m benchmarks.settle --mesh 2x17 --envs 4                               # the paper's bar
    python -m benchmarks.settle --mesh converged --timesteps 2.0 --solver cg --max-step 0.005 --against-jax

``--max-step`` scales the walk's steps down (the last example: steps up to 5 mm per axis, whose first command
lowers the TCP 4.6 mm, short of the converged bar's 8 mm buckling onset); ``--against-jax`` checks that MuJoCo C's
settled shape is the JAX engine's.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from benchmarks.common import DOWN, MAX_STEP, check_mesh, commands, mesh_params


def settle_trace(mesh: str, timesteps: list[float], envs: int, max_steps: int, solver: str,
                 max_step: float = MAX_STEP, against_jax: bool = False) -> list[dict]:
    """Per timestep h (s) and environment: the command (3,) m, the seconds of its control step, and the fastest
    vertex's speed (m/s) after the path is followed and one mj_step, then after each further mj_step, until it is
    below ``settle_tol`` or ``max_steps`` steps have run. ``max_step``: the walk's largest step per axis, m.

    With ``against_jax`` each row also has ``jax_distance``: the largest distance (m) between MuJoCo C's feature
    points at the end and those of the JAX engine's control step (``sim.move_tcp``) on the same command."""
    from mjx_dlo import sim

    model = sim.load(**mesh_params(mesh))
    t0 = time.perf_counter()
    _ = model.mj_model  # compiled on first read (the converged bar: minutes)
    print(f"# MuJoCo C scene of the {mesh} mesh compiled in {time.perf_counter() - t0:.0f} s", flush=True)
    walk = commands(envs, 1, max_step=max_step)
    jax_features = _jax_features(model, walk[0]) if against_jax else None
    out = []
    for h in timesteps:
        ref = sim.MujocoBackend(model, timestep=h, solver=solver, max_settle_steps=1)
        for e in range(envs):
            t0 = time.perf_counter()
            st = ref.move_tcp(ref.init(), walk[0, e], DOWN)  # the joint path, then one settle step
            speeds = [float(ref.max_speed(st.qvel))]
            warnings = st.warnings
            while speeds[-1] >= ref.settle_tol and len(speeds) < max_steps:
                st = ref.settle(st)
                speeds.append(float(ref.max_speed(st.qvel)))
                warnings += st.warnings
            row = {"timestep": h, "env": e, "command": walk[0, e].tolist(), "seconds": time.perf_counter() - t0,
                   "settled": speeds[-1] < ref.settle_tol, "warnings": warnings, "speeds": speeds}
            if against_jax:
                row["jax_distance"] = float(np.linalg.norm(ref.features(st) - jax_features[e], axis=-1).max())
            print(json.dumps(row), flush=True)
            out.append(row)
    return out


def _jax_features(model, targets: np.ndarray) -> np.ndarray:
    """(n, 4, 3) m: the feature points after the JAX engine's control step from rest to each of ``targets`` (n, 3)
    m, the TCP pointing down."""
    import jax
    import jax.numpy as jnp

    from mjx_dlo import sim

    move = jax.jit(lambda p: sim.features(model, sim.move_tcp(model, sim.init(model), p, jnp.asarray(DOWN))))
    t0 = time.perf_counter()
    out = np.stack([np.asarray(move(jnp.asarray(p))) for p in targets])
    print(f"# the JAX engine's {len(targets)} control steps (with the compile): {time.perf_counter() - t0:.0f} s",
          flush=True)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--mesh", default="2x17", type=check_mesh, help="NxL or a mesh name (paper, fine, converged, ...)")
    ap.add_argument("--timesteps", type=float, nargs="+", default=[2.0], help="MuJoCo C timesteps, s")
    ap.add_argument("--envs", type=int, default=2, help="environments (the walk's first commands)")
    ap.add_argument("--max-steps", type=int, default=26, help="mj_steps after which a settle is given up")
    ap.add_argument("--solver", default="newton", help="MuJoCo C's constraint solver: newton or cg")
    ap.add_argument("--max-step", type=float, default=MAX_STEP,
                    help="the walk's largest step per axis, m (default 0.045, the position agent's largest action)")
    ap.add_argument("--against-jax", action="store_true",
                    help="also run each command on the JAX engine and report how far the feature points end apart")
    ap.add_argument("--json", help="write the rows here as JSON")
    args = ap.parse_args()
    from mjx_dlo.sim.mujoco import SOLVERS

    if args.solver not in SOLVERS or min(args.envs, args.max_steps, *args.timesteps, args.max_step) <= 0:
        raise SystemExit(f"--solver one of {', '.join(SOLVERS)}; --envs, --max-steps, --timesteps and --max-step "
                         "positive")
    rows = settle_trace(args.mesh, args.timesteps, args.envs, args.max_steps, args.solver, args.max_step,
                        args.against_jax)
    for r in rows:
        s = np.asarray(r["speeds"])
        print(f"h = {r['timestep']:g} s, env {r['env']}: {'settled' if r['settled'] else 'not settled'} after "
              f"{len(s)} settle steps ({r['seconds']:.0f} s); slowest {s.min():.2g} m/s, last {s[-1]:.2g} m/s; "
              f"{r['warnings']} MuJoCo warnings"
              + (f"; feature points {1000 * r['jax_distance']:.3g} mm from the JAX engine's" if "jax_distance" in r
                 else ""))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
