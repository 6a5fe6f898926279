"""``python -m mjx_dlo``: bend the bar with a short gripper path on both engines and compare them.

Loads the paper's scene, runs the same sequence of control steps (TCP moves of up to 4.5 cm, then
settle) on the JAX flex engine (one environment, and a batch under ``jax.vmap``) and on MuJoCo's C
engine (at its default 20 ms step and at 2 s, its fastest that settles to the same shape), and prints the
feature points, the JAX-vs-MuJoCo agreement and the throughput of each.
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="python -m mjx_dlo", description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=6, help="control steps along the path")
    ap.add_argument("--batch", type=int, default=64, help="environments in the batched JAX run")
    ap.add_argument("--length", type=float, default=1.03, help="bar length, m")
    ap.add_argument("--young", type=float, default=2.5e6, help="Young's modulus, Pa")
    args = ap.parse_args(argv)

    import jax
    import jax.numpy as jnp
    from tqdm import tqdm

    from mjx_dlo import sim
    from mjx_dlo.sim.transforms import mat_to_quat, rot_x, rot_y

    t0 = time.perf_counter()
    model = sim.load(length=args.length, young=args.young)
    p = model.params
    print(f"scene: bar {p.length:.2f} m, E = {p.young / 1e6:.2f} MPa, {model.flex.x0.shape[0]} vertices, "
          f"{model.flex.tets.shape[0]} tetrahedra (compiled in {time.perf_counter() - t0:.1f} s)")

    # A path that bends the bar sideways and tilts the gripper: 3 cm steps down, forward and to the side.
    home = np.array([0.5545, 0.0, 0.5211])
    path = [home + k * np.array([-0.015, 0.02, -0.02]) for k in range(1, args.steps + 1)]
    quats = [np.asarray(mat_to_quat(rot_x(jnp.pi) @ rot_x(0.05 * k) @ rot_y(-0.03 * k)))
             for k in range(1, args.steps + 1)]

    move = jax.jit(lambda s, pos, q: sim.move_tcp(model, s, pos, q))
    state = sim.init(model)
    t0 = time.perf_counter()
    jax.block_until_ready(move(state, jnp.asarray(path[0]), jnp.asarray(quats[0])))
    print(f"JAX control step compiled in {time.perf_counter() - t0:.1f} s")
    t0 = time.perf_counter()
    for pos, q in tqdm(list(zip(path, quats, strict=True)), desc="JAX engine", unit="step"):
        state = move(state, jnp.asarray(pos), jnp.asarray(q))
        if bool(state.rejected):
            print(f"  command {pos} rejected: {sim.REASONS[int(state.reason)]}")
    jax.block_until_ready(state)
    t_jax = (time.perf_counter() - t0) / args.steps
    f_jax = np.asarray(sim.features(model, state))

    # MuJoCo C at its default 20 ms step, and at 2 s: its fastest timestep that still settles to the same shape
    # (benchmarks/RESULTS.md, "MuJoCo C's timestep"), the one the benchmarks compare against.
    t_mj, f_mj = {}, {}
    for h in MUJOCO_TIMESTEPS:
        ref = sim.MujocoBackend(model, timestep=h)
        r = ref.init()
        ref.move_tcp(r, path[0], quats[0])  # warm-up (compiles the IK)
        t0 = time.perf_counter()
        for pos, q in tqdm(list(zip(path, quats, strict=True)), desc=f"MuJoCo C, h = {h:g} s", unit="step"):
            r = ref.move_tcp(r, pos, q)
        t_mj[h] = (time.perf_counter() - t0) / args.steps
        f_mj[h] = ref.features(r)

    batch = args.batch
    bmove = jax.jit(jax.vmap(lambda s, pos, q: sim.move_tcp(model, s, pos, q)))
    bstate = jax.vmap(lambda _: sim.init(model))(jnp.arange(batch))
    rng = np.random.default_rng(0)
    targets = [home + rng.uniform(-0.045, 0.045, (batch, 3)) for _ in range(3)]
    down = jnp.broadcast_to(jnp.asarray(quats[0]), (batch, 4))
    bstate = bmove(bstate, jnp.asarray(targets[0]), down)
    jax.block_until_ready(bstate)
    t0 = time.perf_counter()
    for tgt in targets[1:]:
        bstate = bmove(bstate, jnp.asarray(tgt), down)
    jax.block_until_ready(bstate)
    t_batch = (time.perf_counter() - t0) / (2 * batch)

    h0, h1 = MUJOCO_TIMESTEPS
    print("\nfeature points after the path (m):")
    print(f"        JAX engine                    MuJoCo C, h = {h0:g} s            |diff| mm   (h = {h1:g} s)")
    for a, b, c in zip(f_jax, f_mj[h0], f_mj[h1], strict=True):
        print(f"  {np.array2string(a, precision=4):28s}  {np.array2string(b, precision=4):28s}  "
              f"{np.linalg.norm(a - b) * 1e3:.3f}       {np.linalg.norm(a - c) * 1e3:.3f}")
    print(f"\ncontrol steps/s: JAX 1 env {1 / t_jax:.0f}, JAX {batch} envs (vmap) {1 / t_batch:.0f}; MuJoCo C "
          f"1 thread {1 / t_mj[h0]:.0f} at h = {h0:g} s, {1 / t_mj[h1]:.0f} at h = {h1:g} s")
    print("(the benchmarks: python -m benchmarks.sim; results in benchmarks/RESULTS.md)")


#: MuJoCo C's timesteps in the demo, s: the backend's default, and its fastest that reaches the same settled shape.
MUJOCO_TIMESTEPS = (0.02, 2.0)


if __name__ == "__main__":
    main()
