"""Stress run of ``sim.move_tcp_batch`` split over several host (CPU) devices, with a hang watchdog.

XLA's CPU runtime hangs on 2 host devices for some programs: every thread idle, the result never ready
(``benchmarks/RESULTS.md``, "Hangs of XLA's CPU runtime on host devices"). This runs the same random TCP
commands as ``benchmarks/sim.py`` for many control steps (the bars start over from rest every ``--reset``
steps, so they stay in the pose box) and reports either the rate or, when one control step takes longer than
``--watchdog`` seconds, that it hung. The process exits with status 0 when every step finished, 3 on a hang.

    python -m benchmarks.devices                          # 2 devices, 256 environments, chunk 64, 24 steps
    python -m benchmarks.devices --batch 512 --steps 40   # 256 environments per device

The chunk is capped at ``sim.MAX_MESH_CHUNK`` on host devices (``sim.mesh_chunk``).
"""

from __future__ import annotations

import argparse
import os
import sys
import threading
import time


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--devices", type=int, default=2)
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--chunk", type=int, default=64)
    ap.add_argument("--steps", type=int, default=24, help="control steps after the first (compiling) one")
    ap.add_argument("--reset", type=int, default=8, help="start the bars over from rest every this many steps")
    ap.add_argument("--watchdog", type=float, default=120.0, help="seconds one control step may take")
    args = ap.parse_args()
    from benchmarks.common import xla_flags_with_host_devices

    os.environ["XLA_FLAGS"] = xla_flags_with_host_devices(args.devices)
    import warnings

    import jax
    import jax.numpy as jnp

    from benchmarks.common import DOWN, commands, env_mesh
    from mjx_dlo import sim

    model = sim.load()
    cmd = commands(args.batch, args.steps + 1)
    mesh, put = env_mesh(args.devices)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the chunk cap's warning: this script asks for what it measures
        move = jax.jit(lambda s, p, q: sim.move_tcp_batch(model, s, p, q, chunk=args.chunk, mesh=mesh))
        rest = put(jax.vmap(lambda _: sim.init(model))(jnp.arange(args.batch)))
        quat = put(jnp.broadcast_to(jnp.asarray(DOWN), (args.batch, 4)))
        last = [time.perf_counter()]
        done = threading.Event()

        def watchdog():
            while not done.wait(1.0):
                if time.perf_counter() - last[0] > args.watchdog:
                    print(f"HUNG: no control step finished in {args.watchdog:.0f} s "
                          f"({args.devices} host devices, chunk {args.chunk}, {args.batch} environments)", flush=True)
                    os._exit(3)

        threading.Thread(target=watchdog, daemon=True).start()
        state, t0 = rest, None
        for k in range(args.steps + 1):
            if k % args.reset == 0:
                state = rest
            state = jax.block_until_ready(move(state, put(cmd[k]), quat))
            last[0] = time.perf_counter()
            if k == 0:
                t0 = last[0]
        done.set()
    wall = time.perf_counter() - t0
    print(f"done: {args.steps} control steps of {args.batch} environments on {args.devices} host devices, "
          f"chunk {args.chunk}: {args.batch * args.steps / wall:.1f} control steps/s", flush=True)
    sys.exit(0)


if __name__ == "__main__":
    main()
