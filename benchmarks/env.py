"""Environment throughput, goal-set generation time, and how much the path to a goal matters.

    python -m benchmarks.env steps                 # env steps/s in position mode at 1, 64, 256, 1024 envs
    python -m benchmarks.env generate              # time to generate every goal set (long: all 6 sets)
    python -m benchmarks.env straight --n 200      # straight approach to each goal's TCP pose: the
                                                   # fraction that ends within 5 cm (figure in docs/figures)
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import mjx_dlo
from mjx_dlo import sim
from mjx_dlo.envs import goals, workspace


def bench_steps(batches: list[int], steps: int, n_per_zeta: int, chunk: int) -> None:
    """Env steps/s of ``jit(vmap(env.step))`` and of the chunked ``jax.lax.map(env.step, batch_size=chunk)``."""
    model = sim.load()
    gs = goals.load_or_generate(model, "seen", n_per_zeta=n_per_zeta)
    env = mjx_dlo.make("position", goals=gs, model=model)
    print("| envs | stepping | env steps/s | compile s | rejected | diverged |\n|---|---|---|---|---|---|")
    for b in batches:
        variants = [("vmap", jax.vmap(env.step))]
        if b > chunk:
            variants.append((f"lax.map, chunks of {chunk}",
                             lambda s, a: jax.lax.map(lambda x: env.step(*x), (s, a), batch_size=chunk)))
        for name, fn in variants:
            step = jax.jit(fn)
            s = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), b))
            key = jax.random.PRNGKey(1)
            t0 = time.perf_counter()
            s = step(s, jax.random.uniform(key, (b, 3), minval=-1, maxval=1))
            jax.block_until_ready(s)
            compile_s = time.perf_counter() - t0
            t0 = time.perf_counter()
            rej = div = 0.0
            for k in range(steps):
                s = step(s, jax.random.uniform(jax.random.fold_in(key, k), (b, 3), minval=-1, maxval=1))
                jax.block_until_ready(s)
                rej += float(s.metrics["rejected"].sum())
                div += float(s.metrics["diverged"].sum())
            wall = time.perf_counter() - t0
            print(f"| {b} | {name} | {b * steps / wall:.1f} | {compile_s:.1f} | {rej:.0f} | {div:.0f} |", flush=True)


def bench_generate(sets: list[str], n_per_zeta: int, folder: str) -> None:
    model = sim.load()
    total = 0.0
    print("| set | goals | seconds |\n|---|---|---|")
    for name in sets:
        t0 = time.perf_counter()
        gs = goals.generate(model, name, n_per_zeta=n_per_zeta)
        dt = time.perf_counter() - t0
        total += dt
        goals.save(Path(folder) / f"{name}.npz", gs, model, {"name": name, "n_per_zeta": n_per_zeta})
        print(f"| {name} | {len(gs)} | {dt:.0f} |", flush=True)
    print(f"| all | | {total:.0f} |")


def bench_straight(n: int, n_per_zeta: int, out: str) -> None:
    """Move straight (in 4.5 cm control steps) from the episode start to each goal's recorded TCP position:
    the fraction of goals reproduced within 5 cm measures how much the path that made a goal matters."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    model = sim.load()
    gs = goals.load_or_generate(model, "seen", n_per_zeta=n_per_zeta)
    idx = np.linspace(0, len(gs) - 1, min(n, len(gs))).astype(int)
    g = jax.tree.map(lambda a: a[idx], gs)
    starts = goals.start_states(model, np.asarray(g.zeta))
    quats = jax.vmap(workspace.tcp_quat)(g.zeta)
    arr, _ = goals.pad_paths([np.stack(goals._straight_steps(np.asarray(starts.tcp_pos[i]),
                                                             np.asarray(g.tcp_pos[i])[None]))
                              for i in range(len(idx))])
    states = goals._run_paths(model, starts, quats, arr, chunk=64)
    f = jax.vmap(lambda s: sim.features(model, s))(states)
    err = np.asarray(jnp.max(jnp.linalg.norm(f - g.points, axis=-1), axis=-1))
    zeta = np.asarray(g.zeta)
    labels, fracs = [], []
    for z in workspace.ZETAS:
        m = np.all(np.isclose(zeta, z), axis=1)
        if m.any():
            labels.append(f"({z[0]:+.1f}, {z[1]:+.1f})")
            fracs.append(float(np.mean(err[m] < 0.05)))
    print(f"straight approach reproduces {np.mean(err < 0.05):.1%} of {len(idx)} seen goals within 5 cm "
          f"(median max-point error {np.median(err) * 100:.1f} cm)")
    for lab, fr in zip(labels, fracs, strict=True):
        print(f"  zeta {lab}: {fr:.1%}")
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.6))
    ax[0].bar(labels, fracs, color="tab:blue")
    ax[0].set_ylim(0, 1)
    ax[0].set_ylabel("fraction within 5 cm")
    ax[0].set_xlabel("zeta (x, y), rad")
    ax[0].tick_params(axis="x", rotation=45)
    ax[0].set_title("straight approach to the goal's TCP pose")
    ax[1].hist(err * 100, bins=30, color="tab:orange")
    ax[1].axvline(5, color="k", ls="--")
    ax[1].set_xlabel("max feature-point error, cm")
    ax[1].set_ylabel("goals")
    ax[1].set_title(f"{np.mean(err < 0.05):.0%} of {len(idx)} goals within 5 cm")
    fig.tight_layout()
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    print(f"figure: {out}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    a = sub.add_parser("steps")
    a.add_argument("--batches", type=int, nargs="+", default=[1, 64, 256, 1024])
    a.add_argument("--steps", type=int, default=5)
    a.add_argument("--n-per-zeta", type=int, default=125)
    a.add_argument("--chunk", type=int, default=64)
    b = sub.add_parser("generate")
    b.add_argument("--sets", nargs="+", default=list(goals.SETS))
    b.add_argument("--n-per-zeta", type=int, default=125)
    b.add_argument("--out", default="/tmp/mjx_dlo_goal_bench")
    c = sub.add_parser("straight")
    c.add_argument("--n", type=int, default=200)
    c.add_argument("--n-per-zeta", type=int, default=125)
    c.add_argument("--out", default="docs/figures/straight_approach.png")
    args = ap.parse_args()
    if args.cmd == "steps":
        bench_steps(args.batches, args.steps, args.n_per_zeta, args.chunk)
    elif args.cmd == "generate":
        bench_generate(args.sets, args.n_per_zeta, args.out)
    else:
        bench_straight(args.n, args.n_per_zeta, args.out)


if __name__ == "__main__":
    main()
