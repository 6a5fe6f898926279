"""Training throughput: DDPG updates per second, and what learning costs next to stepping the environments.

    python -m benchmarks.train updates                       # updates/s of the paper's networks at several batches
    python -m benchmarks.train program --mode orientation    # the training program: env steps/s with and without
    python -m benchmarks.train program --mode position --num-envs 64 --chunks 2   # updates (ratio in one run)
    python -m benchmarks.train program --mode position --num-envs 256 --env-chunk 64   # + packed env stepping
    python -m benchmarks.train curve outputs/position/budget30 --out docs/figures/learning_curve.png
    python -m benchmarks.train sweep outputs/position/sweep_*      # settings, rates and eval SR of several runs

Every number is measured after compiling (compile time printed apart), with ``block_until_ready`` before
reading the clock. ``program`` runs the same jitted chunk twice in one process: once with learning (1 update
per vector step) and once with updates disabled (``start_after`` beyond the run), and prints the ratio.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

import mjx_dlo  # noqa: F401  (x64 on, as in training)
from mjx_dlo import ddpg
from mjx_dlo.ddpg import replay
from mjx_dlo.ddpg import train as T


def _device() -> str:
    d = jax.devices()[0]
    return f"{d.platform} ({d.device_kind}), {len(jax.devices())} device(s)"


def bench_updates(batches: list[int], n: int, obs: int, act: int) -> None:
    nets = ddpg.make_networks(obs, act)
    adam_a, adam_c = optax.adam(1e-4), optax.adam(1e-3)
    update = ddpg.make_update(nets, adam_a, adam_c)
    example = {"obs": jnp.zeros(obs, jnp.float32), "action": jnp.zeros(act, jnp.float32),
               "reward": jnp.zeros((), jnp.float32), "next_obs": jnp.zeros(obs, jnp.float32),
               "done": jnp.zeros((), jnp.float32)}
    buf = replay.init(51_200, 256, example)
    key = jax.random.PRNGKey(0)
    for _ in range(buf.capacity_rows):  # fill with random transitions
        key, k = jax.random.split(key)
        buf = replay.insert(buf, jax.tree.map(lambda e, k=k: jax.random.normal(k, (256, *e.shape), jnp.float32),
                                              example))
    print(f"device: {_device()}; networks {nets.hidden}, obs {obs}, action {act}; {n} updates per call")
    print("| batch (workers x per worker) | updates/s | transitions sampled/s | compile s |\n|---|---|---|---|")
    for b in batches:
        workers, per = (32, b // 32) if b >= 4096 else (1, b)

        def run(learner, buf, key, workers=workers, per=per):
            def one(s, k):
                return update(s, replay.sample(buf, k, per, workers))

            return jax.lax.scan(one, learner, jax.random.split(key, n))[0]

        learner = ddpg.init_learner(nets, jax.random.PRNGKey(1), adam_a, adam_c)
        f = jax.jit(run)
        t0 = time.perf_counter()
        c = f.lower(learner, buf, key).compile()
        compile_s = time.perf_counter() - t0
        learner = jax.block_until_ready(c(learner, buf, key))  # warm
        t0 = time.perf_counter()
        reps = 3
        for i in range(reps):
            learner = c(learner, buf, jax.random.fold_in(key, i))
        jax.block_until_ready(learner)
        ups = reps * n / (time.perf_counter() - t0)
        print(f"| {b} ({workers} x {per}) | {ups:.0f} | {ups * b:.3g} | {compile_s:.1f} |", flush=True)


def bench_program(mode: str, num_envs: int, chunks: int, chunk: int, n_per_zeta: int, env_chunk: int | None) -> None:
    base = T.TrainConfig(mode=mode, num_envs=num_envs, n_per_zeta=n_per_zeta, log_every=chunk)
    env = T.make_env(base, progress=False)
    print(f"device: {_device()}; {mode}, {num_envs} envs, chunks of {chunk} vector steps, networks {base.hidden}")
    print("| learning | vector steps/s | transitions/s | updates/s | compile s |\n|---|---|---|---|---|")
    rates = {}
    variants = [(False, None), (True, None)] + ([(True, env_chunk)] if env_chunk else [])
    for learn, ec in variants:
        cfg = dataclasses.replace(base, start_after=None if learn else 10**12, env_chunk=ec)
        prog = T.make_train_step(env, cfg, chunk=chunk)
        epoch = jax.jit(prog.epoch, donate_argnums=0)
        state = jax.jit(prog.init)(jax.random.PRNGKey(0))
        t0 = time.perf_counter()
        state, _ = epoch(state)  # compile + first chunk (also fills the buffer past batch_size)
        jax.block_until_ready(state)
        compile_s = time.perf_counter() - t0
        u0 = int(state.learner.updates)
        t0 = time.perf_counter()
        for _ in range(chunks):
            state, _ = epoch(state)
        jax.block_until_ready(state)
        wall = time.perf_counter() - t0
        sps = chunks * chunk / wall
        rates[learn, ec] = sps
        ups = (int(state.learner.updates) - u0) / wall
        label = ("1 update/step" if learn else "off") + (f", env_chunk {ec}" if ec else "")
        print(f"| {label} | {sps:.2f} | {sps * num_envs:.0f} | {ups:.1f} | {compile_s:.1f} |", flush=True)
    print(f"learning costs {rates[False, None] / rates[True, None]:.2f}x the time of acting + stepping alone")
    if env_chunk:
        print(f"env_chunk {env_chunk}: {rates[True, env_chunk] / rates[True, None]:.2f}x the steps/s of one vmap")


def plot_curves(runs: list[str], out: str) -> None:
    """Learning curves of training runs (their ``metrics.csv``): the success rate of the exploring policy
    (the fraction of environments within delta after each chunk, and of the ended episodes that reached delta at
    some step, the paper's break-on-done success)
    against wall-clock minutes and against transitions."""
    import csv

    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 3.6), layout="constrained")
    ax_t, ax_n = fig.subplots(1, 2, sharey=True)
    for run in runs:
        with open(f"{run}/metrics.csv") as f:
            rows = list(csv.DictReader(f))
        if not rows:
            raise SystemExit(f"{run}/metrics.csv has no rows")
        col = lambda k, rows=rows: np.array([float(r[k]) if r.get(k) not in (None, "") else np.nan for r in rows])  # noqa: E731
        minutes, trans, succ, ep = col("seconds") / 60, col("transitions"), col("success"), col("episode_success")
        name = run.rstrip("/").split("/")[-2] + "/" + run.rstrip("/").split("/")[-1]
        for ax, x in ((ax_t, minutes), (ax_n, trans)):
            ax.plot(x, succ, label=f"{name}: within delta now")
            ok = np.isfinite(ep)
            ax.plot(x[ok], ep[ok], "o-", ms=3, label=f"{name}: episodes that reached delta at some step")
        print(f"{name}: {trans[-1]:,.0f} transitions in {minutes[-1]:.1f} min "
              f"({trans[-1] / (60 * minutes[-1]):.0f}/s), last success {succ[-1]:.3f}")
    ax_t.set_xlabel("wall-clock training time, min")
    ax_n.set_xlabel("transitions")
    ax_t.set_ylabel("success rate (exploring policy, training goals)")
    ax_t.legend(fontsize=7)
    for ax in (ax_t, ax_n):
        ax.grid(alpha=0.3)
    FigureCanvasAgg(fig).print_figure(out, dpi=120)
    print(f"wrote {out}")


def sweep_table(runs: list[str], eval_root: str, agents: list[str] | None = None) -> None:
    """A Markdown table of training runs: their settings, transitions, updates and rates (``metrics.csv``,
    ``config.yaml``), and the success rates of ``eval.py --compare ... --out <eval_root>/<run name>`` where
    that evaluation exists (``compare.csv``)."""
    import csv
    from pathlib import Path

    from omegaconf import OmegaConf

    evals, rows = {}, []
    for run in runs:
        run = Path(run)
        cfg = OmegaConf.to_container(OmegaConf.load(run / "config.yaml"))
        with open(run / "metrics.csv") as f:
            last = list(csv.DictReader(f))[-1]
        sec = float(last["seconds"])
        tr, up = float(last["transitions"]), float(last["updates"])
        row = {"run": run.name, "envs": cfg["num_envs"], "updates/step": cfg["updates_per_step"],
               "batch": cfg["batch_size"], "transitions": f"{tr:,.0f}", "updates": f"{up:,.0f}",
               "min": f"{sec / 60:.1f}", "transitions/s": f"{tr / sec:.0f}", "updates/s": f"{up / sec:.1f}",
               "samples/transition": f"{up * cfg['batch_size'] / tr:.0f}"}
        table = Path(eval_root) / run.name / "compare.csv"
        if table.is_file():
            with open(table) as f:
                for r in csv.DictReader(f):
                    if r["source"] == "ours" and (not agents or r["agent"] in agents):
                        key = f"{r['agent']} {r['set']} {float(r['delta_cm']):g} cm"
                        evals[key] = True
                        row[key] = f"{float(r['sr']):.3f}"
        rows.append(row)
    cols = [c for c in rows[0] if c not in evals] + list(evals)
    print("| " + " | ".join(cols) + " |\n|" + "---|" * len(cols))
    for row in rows:
        print("| " + " | ".join(str(row.get(c, "")) for c in cols) + " |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    a = sub.add_parser("updates")
    a.add_argument("--batches", type=int, nargs="+", default=[128, 1024, 4096])
    a.add_argument("--n", type=int, default=100, help="updates per jitted call")
    a.add_argument("--obs", type=int, default=30)
    a.add_argument("--act", type=int, default=3)
    b = sub.add_parser("program")
    b.add_argument("--mode", default="orientation")
    b.add_argument("--num-envs", type=int, default=32)
    b.add_argument("--chunks", type=int, default=5)
    b.add_argument("--chunk", type=int, default=20)
    b.add_argument("--n-per-zeta", type=int, default=125)
    b.add_argument("--env-chunk", type=int, default=None, help="also time env_chunk (jax.lax.map) stepping")
    c = sub.add_parser("curve")
    c.add_argument("runs", nargs="+", help="training run folders (with metrics.csv)")
    c.add_argument("--out", default="learning_curve.png")
    d = sub.add_parser("sweep")
    d.add_argument("runs", nargs="+", help="training run folders (with metrics.csv and config.yaml)")
    d.add_argument("--eval-root", default="outputs/eval",
                   help="where `eval.py --compare ... --out <root>/<run name>` wrote each run's compare.csv")
    d.add_argument("--agents", nargs="+", help="only these agents' success rates (e.g. multiac6 multiac6*)")
    args = ap.parse_args()
    if args.cmd == "sweep":
        sweep_table(args.runs, args.eval_root, args.agents)
    elif args.cmd == "curve":
        plot_curves(args.runs, args.out)
    elif args.cmd == "updates":
        bench_updates(args.batches, args.n, args.obs, args.act)
    else:
        bench_program(args.mode, args.num_envs, args.chunks, args.chunk, args.n_per_zeta, args.env_chunk)


if __name__ == "__main__":
    main()
