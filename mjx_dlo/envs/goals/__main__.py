"""``python -m mjx_dlo.envs.goals generate [SETS] [--mesh M] [--attachment A] [--n-per-zeta N] [--out DIR]``:
make goal sets (default: every set of :data:`~mjx_dlo.envs.goals.SETS` on the default scene) into the cache
folder or ``--out``; a set already there is loaded, not remade."""

from __future__ import annotations

import argparse
import time

from mjx_dlo import sim
from mjx_dlo.envs.goals import SETS, VAL_N_PER_ZETA, load_or_generate, set_path


def main(argv: list[str] | None = None) -> None:
    """Parse ``argv`` (default ``sys.argv[1:]``) and make the sets it names; a bad mesh is a usage error."""
    ap = argparse.ArgumentParser(prog="python -m mjx_dlo.envs.goals", description="Generate goal-shape sets.")
    sub = ap.add_subparsers(dest="cmd", required=True)
    g = sub.add_parser("generate", help="generate goal sets into the cache folder (or --out)")
    g.add_argument("sets", nargs="*", default=list(SETS), help=f"sets to make (default all: {list(SETS)})")
    g.add_argument("--n-per-zeta", type=int, default=125,
                   help=f"goals per orientation (default 125; {VAL_N_PER_ZETA} for val)")
    g.add_argument("--seed", type=int, default=0)
    g.add_argument("--procedure", choices=["paths", "sequential"], default="paths")
    g.add_argument("--out", help="folder for the files (default: $MJX_DLO_CACHE/goals)")
    g.add_argument("--mesh", default="paper", help="the bar's mesh (sim.load(mesh=...)): paper, fine, converged, "
                                                  "authors, or NxL")
    g.add_argument("--attachment", default="top", help="how the gripper holds the bar: top or authors")
    args = ap.parse_args(argv)
    try:
        model = sim.load(mesh=args.mesh, attachment=args.attachment)
    except ValueError as e:
        ap.error(str(e))
    for name in args.sets:
        t0 = time.perf_counter()
        n = VAL_N_PER_ZETA if name == "val" and args.n_per_zeta == 125 else args.n_per_zeta
        goals = load_or_generate(model, name, seed=args.seed, n_per_zeta=n, procedure=args.procedure,
                                 folder=args.out)
        where = set_path(name, model, args.seed, n, args.procedure, args.out)
        print(f"{name}: {len(goals)} goals in {time.perf_counter() - t0:.0f} s -> {where}")


if __name__ == "__main__":
    main()
