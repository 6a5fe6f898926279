"""Control steps per second of the working tree against a git revision, alternating in one script.

    python -m benchmarks.revisions HEAD~1                      # 256 environments, 4 control steps, 2 rounds
    python -m benchmarks.revisions a925fec --batch 1024 --rounds 3
    python -m benchmarks.revisions HEAD --packings 64x2 128x2 32x2 64x4 256x1   # chunk x inner, one tree
    python -m benchmarks.revisions HEAD --devices 2            # the batch split over 2 host devices
    taskset -c 0 python -m benchmarks.revisions HEAD --kernels # the flex kernels alone, one pinned core

Each measurement is a fresh process that imports ``mjx_dlo`` from one tree (the revision is checked out with
``git worktree`` into a temporary folder, removed at the end) and runs the same random TCP commands
(:func:`benchmarks.common.commands`) through ``sim.move_tcp_batch``, timed after the first (compiling) call.
The trees alternate round by round, so a shared machine's drifting load hits both; compare the ratio.
``--kernels`` times the Newton iteration's parts instead, with the working tree's
:func:`benchmarks.sim.profile` run on each tree's ``mjx_dlo`` (``jit(vmap(...))`` over ``--batch`` bent bars at
equilibrium after one random control step, with the gripper then moved by 2 mm; µs per environment, median of
40 calls): forces, energy, the Hessian blocks, their block Cholesky, one block solve, ``statics.newton_step`` and IK.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from benchmarks.common import DOWN, commands

ROOT = Path(__file__).resolve().parents[1]

WORKER = r"""
import json, os, sys, time
devices = int(sys.argv[5])
if devices > 1:
    os.environ["XLA_FLAGS"] = os.environ.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={devices}"
sys.path.insert(0, sys.argv[1])
import jax, jax.numpy as jnp, numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec
from mjx_dlo import sim
cmd = np.load(sys.argv[2]); chunk, inner = int(sys.argv[3]), int(sys.argv[4])
model = sim.load()
batch = cmd.shape[1]
mesh = Mesh(np.array(jax.devices()[:devices]), ("env",)) if devices > 1 else None
put = (lambda a: jax.device_put(a, NamedSharding(mesh, PartitionSpec("env")))) if mesh else (lambda a: a)
quat = put(jnp.broadcast_to(jnp.asarray(DOWN), (batch, 4)))
move = jax.jit(lambda s, p: sim.move_tcp_batch(model, s, p, quat, chunk=chunk, inner=inner, mesh=mesh))
state = put(jax.vmap(lambda _: sim.init(model))(jnp.arange(batch)))
t0 = time.perf_counter()
state = jax.block_until_ready(move(state, put(jnp.asarray(cmd[0]))))
compile_s = time.perf_counter() - t0
iters = 0
t0 = time.perf_counter()
for k in range(1, len(cmd)):
    state = jax.block_until_ready(move(state, put(jnp.asarray(cmd[k]))))
    iters += int(np.sum(state.iterations))
wall = time.perf_counter() - t0
steps = batch * (len(cmd) - 1)
print(json.dumps({"ctrl_steps_per_s": steps / wall, "iterations_per_ctrl": iters / steps,
                  "us_per_env_iteration": wall / iters * 1e6, "compile_s": compile_s}))
""".replace("DOWN", repr(DOWN.tolist()))

# The working tree's ``benchmarks.sim.profile``, run on the ``mjx_dlo`` of the tree at argv[1]: one definition of
# the timed parts and their inputs for both trees.
KERNELS = r"""
import importlib.util, json, sys
from pathlib import Path
sys.path.insert(0, sys.argv[1])
# the working tree's shared helper, whatever the other tree holds under benchmarks/
common = importlib.util.spec_from_file_location("benchmarks.common", Path(sys.argv[3]).with_name("common.py"))
sys.modules["benchmarks.common"] = importlib.util.module_from_spec(common)
common.loader.exec_module(sys.modules["benchmarks.common"])
spec = importlib.util.spec_from_file_location("profile_source", sys.argv[3])
source = importlib.util.module_from_spec(spec)
spec.loader.exec_module(source)
print(json.dumps(dict(source.profile(int(sys.argv[2])))))
"""


def _run(code: str, *args) -> dict:
    out = subprocess.run([sys.executable, "-c", code, *map(str, args)], capture_output=True, text=True, check=False)
    if out.returncode:
        raise SystemExit(f"worker failed in {args[0]}:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def measure(tree: Path, cmd_file: Path, chunk: int, inner: int, devices: int = 1) -> dict:
    return _run(WORKER, tree, cmd_file, chunk, inner, devices)


def _git(*args: str) -> str:
    return subprocess.run(["git", "-C", str(ROOT), *args], capture_output=True, text=True, check=True).stdout.strip()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("revision", help="git revision to compare the working tree against (HEAD: the last commit)")
    ap.add_argument("--batch", type=int, default=None, help="environments (default 256; 64 with --kernels)")
    ap.add_argument("--steps", type=int, default=4, help="timed control steps per measurement")
    ap.add_argument("--rounds", type=int, default=2, help="alternating rounds (revision, then working tree)")
    ap.add_argument("--packings", nargs="+", default=["64x2"], metavar="CHUNKxINNER",
                    help="move_tcp_batch chunk and inner iterations, e.g. 64x2 128x2; with several, only the "
                         "working tree is measured, once per packing and round")
    ap.add_argument("--devices", type=int, default=1,
                    help="host devices to split the batch over (sim.move_tcp_batch's mesh), one thread each")
    ap.add_argument("--kernels", action="store_true",
                    help="time the Newton iteration's parts instead (--batch 64 unless given)")
    args = ap.parse_args()
    if args.kernels:
        return kernels(args)
    args.batch = args.batch or 256
    try:
        packings = [tuple(int(v) for v in p.lower().split("x")) for p in args.packings]
        assert all(len(p) == 2 and min(p) > 0 for p in packings)
    except (ValueError, AssertionError):
        ap.error(f"--packings takes CHUNKxINNER pairs of positive integers, got {args.packings}")
    sha = _git("rev-parse", "--short", args.revision)
    dirty = bool(_git("status", "--porcelain", "--untracked-files=no"))
    print(f"# benchmarks/revisions.py  working tree ({_git('rev-parse', '--short', 'HEAD')}"
          f"{' + changes' if dirty else ''}) against {args.revision} = {sha}; {args.batch} environments, "
          f"{args.steps} control steps, {args.devices} host device(s)", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        cmd_file = Path(tmp) / "commands.npy"
        np.save(cmd_file, commands(args.batch, args.steps + 1))
        trees = {"working tree": ROOT}
        if len(packings) == 1:
            old = Path(tmp) / "old"
            _git("worktree", "add", "--detach", str(old), sha)
            trees = {sha: old, "working tree": ROOT}
        try:
            rows = []
            for r in range(args.rounds):
                for name, tree in trees.items():
                    for chunk, inner in packings:
                        row = {"round": r + 1, "tree": name, "chunk": chunk, "inner": inner,
                               **measure(tree, cmd_file, chunk, inner, args.devices)}
                        print(json.dumps(row), flush=True)
                        rows.append(row)
        finally:
            if len(trees) > 1:
                _git("worktree", "remove", "--force", str(old))
    print("\n| round | tree | chunk x inner | control steps/s | iterations / control step | µs per env-iteration |")
    print("|---|---|---|---|---|---|")
    for row in rows:
        print(f"| {row['round']} | {row['tree']} | {row['chunk']} x {row['inner']} | {row['ctrl_steps_per_s']:.1f} | "
              f"{row['iterations_per_ctrl']:.2f} | {row['us_per_env_iteration']:.1f} |")
    if len(trees) > 1:
        new = [r["ctrl_steps_per_s"] for r in rows if r["tree"] == "working tree"]
        ref = [r["ctrl_steps_per_s"] for r in rows if r["tree"] == sha]
        print(f"\nworking tree / {sha}: " + ", ".join(f"{a / b:.2f}" for a, b in zip(new, ref, strict=True)))


def kernels(args) -> None:
    """``--kernels``: the flex kernels of the working tree against the revision, alternating."""
    batch = args.batch or 64
    sha = _git("rev-parse", "--short", args.revision)
    print(f"# benchmarks/revisions.py --kernels  working tree against {args.revision} = {sha}; {batch} environments",
          flush=True)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        old = Path(tmp) / "old"
        source = ROOT / "benchmarks" / "sim.py"
        _git("worktree", "add", "--detach", str(old), sha)
        try:
            for r in range(args.rounds):
                for name, tree in ((sha, old), ("working tree", ROOT)):
                    rows.append({"round": r + 1, "tree": name, **_run(KERNELS, tree, batch, source)})
                    print(json.dumps(rows[-1]), flush=True)
        finally:
            _git("worktree", "remove", "--force", str(old))
    parts = [k for k in rows[0] if k not in ("round", "tree")]
    print("\n| round | tree | " + " | ".join(f"{p} (µs/env)" for p in parts) + " |")
    print("|---|---|" + "---|" * len(parts))
    for row in rows:
        print(f"| {row['round']} | {row['tree']} | " + " | ".join(f"{row[p]:.1f}" for p in parts) + " |")
    for p in parts:
        ratios = [a[p] / b[p] for a, b in zip(rows[0::2], rows[1::2], strict=True)]
        print(f"{p}: {sha} / working tree = " + ", ".join(f"{v:.2f}" for v in ratios))


if __name__ == "__main__":
    main()
