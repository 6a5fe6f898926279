"""The cost of derivatives of the settled bar against a forward control step, same batch, side by side.

Each round times, on the same batch of bars and the same random TCP walk (``benchmarks.common.commands``):

- ``forward``: ``jit(vmap(sim.move_tcp))``, the control step;
- ``jacobian``: ``jit(vmap(jacfwd(features o move_tcp)))`` with respect to the commanded position (4 x 3 x 3 per
  bar: the forward step plus three implicit-function tangents, :mod:`mjx_dlo.sim.implicit`);
- ``grad``: ``jit(vmap(grad(loss o move_tcp)))`` of a squared feature error (reverse mode, one solve with H).

and reports each derivative's time as a ratio to the forward step's in that round (the machine's drift cancels).

    python -m benchmarks.grad                       # 32 bars, 5 rounds
    python -m benchmarks.grad --batch 64 --rounds 3
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from benchmarks.common import DOWN, commands


def run(batch: int, rounds: int, seed: int = 0) -> dict:
    import jax
    import jax.numpy as jnp

    from mjx_dlo import sim

    model = sim.load()
    s0 = jax.vmap(lambda _: sim.init(model))(jnp.arange(batch))
    walk = commands(batch, rounds + 2, seed)
    quat = jnp.broadcast_to(jnp.asarray(DOWN), (batch, 4))

    def features(s, p, q):
        return sim.features(model, sim.move_tcp(model, s, p, q))

    def loss(s, p, q):
        return jnp.sum((features(s, p, q) - features(s, s.tcp_pos, q)) ** 2)

    programs = {
        "forward": jax.jit(jax.vmap(lambda s, p, q: sim.move_tcp(model, s, p, q))),
        "jacobian": jax.jit(jax.vmap(jax.jacfwd(features, argnums=1))),
        "grad": jax.jit(jax.vmap(jax.grad(loss, argnums=1))),
    }
    states = programs["forward"](s0, jnp.asarray(walk[0]), quat)  # a bent start, and every program compiled
    for f in programs.values():
        jax.block_until_ready(f(states, jnp.asarray(walk[1]), quat))
    rows = []
    for r in range(rounds):
        target = jnp.asarray(walk[r + 2])
        t = {}
        names = list(programs) if r % 2 == 0 else list(programs)[::-1]  # alternate the order: drift cancels
        for name in names:
            f = programs[name]
            t0 = time.perf_counter()
            jax.block_until_ready(f(states, target, quat))
            t[name] = time.perf_counter() - t0
        rows.append(t)
        states = programs["forward"](states, target, quat)
    sec = {k: np.array([row[k] for row in rows]) for k in programs}
    return {"batch": batch, "rounds": rounds, "seconds": {k: v.tolist() for k, v in sec.items()},
            "ratio": {k: (sec[k] / sec["forward"]).tolist() for k in ("jacobian", "grad")}}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.grad", description=__doc__.split("\n\n")[0])
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--rounds", type=int, default=5)
    args = ap.parse_args(argv)
    res = run(args.batch, args.rounds)
    print(f"{args.batch} bars, {args.rounds} rounds; forward control step "
          f"{1e3 * np.median(res['seconds']['forward']):.0f} ms (median)")
    for k, v in res["ratio"].items():
        print(f"  {k} / forward: median {np.median(v):.2f} (range {min(v):.2f}-{max(v):.2f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
