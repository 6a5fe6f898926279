"""How long a control step takes to trace and compile, by LLVM optimisation level, in fresh processes.

Most of a short run's time (a test, a first training step, a small evaluation) is XLA compiling the control
step, not running it. This script measures, for ``jit(vmap(sim.move_tcp))`` and ``jit(sim.move_tcp_batch)``:
the StableHLO operations of the traced program, the time to trace and lower it, XLA's compile time, and the
first run (one control step of random 3 cm moves from rest). Each LLVM level (``--xla_backend_optimization_level``)
runs in its own process, and the levels alternate round by round, so the machine's drift hits all of them.

    python -m benchmarks.compile                          # levels default and 0, 32 environments, 2 rounds
    taskset -c 0 python -m benchmarks.compile --levels default 0 1 2 --rounds 3
    python -m benchmarks.compile --tree /tmp/old --levels default   # mjx_dlo of another checkout (git worktree)
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

WORKER = r"""
import json, sys, time
import jax, jax.numpy as jnp, numpy as np
import mjx_dlo
from mjx_dlo import sim
n, chunk = int(sys.argv[1]), int(sys.argv[2])
model = sim.load()
s0 = jax.vmap(lambda _: sim.init(model))(jnp.arange(n))
rng = np.random.default_rng(0)
pos = jnp.asarray(np.asarray(s0.tcp_pos) + rng.uniform(-0.03, 0.03, (n, 3)))
quat = s0.tcp_quat
out = {"package": mjx_dlo.__file__}
for name, f in (("vmap", jax.jit(jax.vmap(lambda s, p, q: sim.move_tcp(model, s, p, q)))),
                ("batch", jax.jit(lambda s, p, q: sim.move_tcp_batch(model, s, p, q, chunk=chunk)))):
    t0 = time.perf_counter()
    lowered = f.lower(s0, pos, quat)
    t1 = time.perf_counter()
    ops = lowered.as_text().count(" = stablehlo.")
    t2 = time.perf_counter()
    compiled = lowered.compile()
    t3 = time.perf_counter()
    state = jax.block_until_ready(compiled(s0, pos, quat))
    t4 = time.perf_counter()
    out[name] = {"ops": ops, "lower_s": t1 - t0, "compile_s": t3 - t2, "run_s": t4 - t3,
                 "iterations": int(np.sum(state.iterations))}
print(json.dumps(out))
"""


def measure(level: str, batch: int, chunk: int, tree: Path = ROOT) -> dict:
    """One fresh process at LLVM level ``level`` ("default": XLA_FLAGS without a level), importing ``mjx_dlo``
    from the checkout at ``tree``."""
    flags = [f for f in os.environ.get("XLA_FLAGS", "").split() if not f.startswith("--xla_backend_optimization_level")]
    if level != "default":
        flags.append(f"--xla_backend_optimization_level={level}")
    env = {**os.environ, "XLA_FLAGS": " ".join(flags), "PYTHONPATH": str(tree)}
    # cwd = the tree: ``python -c`` puts the working directory first on sys.path, ahead of PYTHONPATH
    r = subprocess.run([sys.executable, "-c", WORKER, str(batch), str(chunk)], cwd=tree, env=env,
                       capture_output=True, text=True, check=False)
    if r.returncode:
        raise SystemExit(f"worker at level {level} failed:\n{r.stderr[-3000:]}")
    out = json.loads(r.stdout.strip().splitlines()[-1])
    package = Path(out.pop("package")).resolve()
    if not package.is_relative_to(tree.resolve()):
        raise SystemExit(f"the worker imported mjx_dlo from {package}, not from {tree}")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--levels", nargs="+", default=["default", "0"],
                    help="LLVM optimisation levels to compare (0-3, or default)")
    ap.add_argument("--batch", type=int, default=32, help="environments")
    ap.add_argument("--chunk", type=int, default=16, help="move_tcp_batch chunk")
    ap.add_argument("--rounds", type=int, default=2, help="alternating rounds over the levels")
    ap.add_argument("--tree", type=Path, default=ROOT, help="checkout whose mjx_dlo is measured (default: this one)")
    args = ap.parse_args()
    if not (args.tree / "mjx_dlo" / "sim.py").is_file():
        ap.error(f"--tree {args.tree}: no mjx_dlo package there")
    bad = [lv for lv in args.levels if lv != "default" and lv not in ("0", "1", "2", "3")]
    if bad:
        ap.error(f"--levels takes 0, 1, 2, 3 or default, got {bad}")
    if args.batch < 1 or args.chunk < 1 or args.rounds < 1:
        ap.error("--batch, --chunk and --rounds must be positive")
    print(f"# benchmarks/compile.py  {args.tree}: {args.batch} environments, chunk {args.chunk}, "
          f"levels {args.levels}", flush=True)
    rows = []
    for r in range(args.rounds):
        for level in args.levels:
            res = measure(level, args.batch, args.chunk, args.tree)
            for program, m in res.items():
                row = {"round": r + 1, "level": level, "program": program, **m}
                print(json.dumps(row), flush=True)
                rows.append(row)
    print("\n| round | LLVM level | program | StableHLO ops | trace + lower s | XLA compile s | first run s | "
          "Newton iterations |")
    print("|---|---|---|---|---|---|---|---|")
    for row in rows:
        print(f"| {row['round']} | {row['level']} | {row['program']} | {row['ops']:,} | {row['lower_s']:.1f} | "
              f"{row['compile_s']:.1f} | {row['run_s']:.2f} | {row['iterations']} |")


if __name__ == "__main__":
    main()
