"""The same results before and after a change: the working tree against a git revision, each in its own process.

Three checks, each run on both trees' ``mjx_dlo`` with the same inputs:

- **goal generation**: a small ``seen`` set generated from scratch (8 orientations x ``--goals`` goals): every
  goal point within 1e-12 m;
- **training**: a short position training (``--envs`` environments x ``--episodes`` episodes of ``--length``
  steps, 10-step chunks, updates from the first full batch): the final actor's parameters to round-off
  (relative 1e-5), the same episode count and returns within 1e-5;
- **evaluation**: the shipped Agent_p (reward max, seed 0) on the first ``--eval-goals`` goals of the shipped
  ``unseen`` set, 30 steps: the same successes and failures, final errors within 1e-6 m.

    python -m benchmarks.same_results --revision HEAD~3      # the working tree against three commits back
    python -m benchmarks.same_results --revision main --goals 2 --episodes 2    # quicker

Exit status 0 when all three agree, 1 otherwise. The revision is checked out into a temporary git worktree.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

WORKER = r"""
import json, sys
sys.path.insert(0, sys.argv[1])
out, n_goals, envs, episodes, length, eval_goals = sys.argv[2], *map(int, sys.argv[3:8])
import jax
import numpy as np
import mjx_dlo
from mjx_dlo import artifacts, sim
try:
    from mjx_dlo.envs import goals
    from mjx_dlo.ddpg import train as T
except ImportError:  # a tree of the flat layout (mjx_dlo.goals, mjx_dlo.train)
    from mjx_dlo import goals
    from mjx_dlo import train as T
from mjx_dlo.ddpg import load_policy
from mjx_dlo.evaluate.episodes import run_episodes

model = sim.load()
gs = goals.generate(model, "seen", n_per_zeta=n_goals, seed=0, progress=False)
env = mjx_dlo.make("position", goals=gs, model=model)
cfg = T.TrainConfig(mode="position", num_envs=envs, episodes=episodes, episode_length=length, batch_size=16,
                    buffer_size=envs * episodes * length, log_every=10, checkpoint_every=0, seed=0)
state, summary = T.train(cfg, env, log=lambda *a, **k: None)
actor = np.concatenate([np.ravel(np.asarray(a, np.float64)) for a in jax.tree.leaves(state.learner.actor)])
test = goals.load_or_generate(model, "unseen", progress=False)
tenv = mjx_dlo.make("position", goals=test, model=model)
policy = load_policy(artifacts.agent("position:max", 0))
ep = run_episodes(tenv, policy.networks.act, policy.params, np.arange(eval_goals), steps=30, stop=tenv.delta)
final, ok, _ = ep.outcome(tenv.delta, "reward")
np.savez(out, goal_points=np.asarray(gs.points), actor=actor, returns=np.asarray(state.ep_return, np.float64),
         episodes=np.asarray(int(state.episodes)), success=np.asarray(ok), final=np.asarray(final, np.float64))
"""


def _git(*args: str) -> str:
    return subprocess.run(["git", "-C", str(ROOT), *args], capture_output=True, text=True, check=True).stdout.strip()


def run_tree(tree: Path, out: Path, args) -> dict[str, np.ndarray]:
    """The three checks' raw results on the ``mjx_dlo`` of ``tree``."""
    r = subprocess.run([sys.executable, "-c", WORKER, str(tree), str(out), str(args.goals), str(args.envs),
                        str(args.episodes), str(args.length), str(args.eval_goals)],
                       capture_output=True, text=True, check=False)
    if r.returncode:
        raise SystemExit(f"the worker failed on {tree}:\n{r.stderr[-3000:]}")
    with np.load(out) as f:
        return {k: f[k] for k in f.files}


def compare(new: dict, old: dict) -> dict[str, dict]:
    """Per check: the largest difference found and whether it is within the check's tolerance."""
    goal = float(np.max(np.abs(new["goal_points"] - old["goal_points"])))
    actor = float(np.max(np.abs(new["actor"] - old["actor"]) / (np.abs(old["actor"]) + 1e-3)))
    ret = float(np.max(np.abs(new["returns"] - old["returns"])))
    same_ok = bool(np.array_equal(new["success"], old["success"]))
    final = float(np.max(np.abs(new["final"] - old["final"])))
    return {
        "goal generation": {"max |dx| m": goal, "agree": goal <= 1e-12},
        "training": {"max relative actor difference": actor, "max return difference": ret,
                     "agree": actor <= 1e-5 and ret <= 1e-5 and int(new["episodes"]) == int(old["episodes"])},
        "evaluation": {"same successes": same_ok, "successes": int(np.sum(new["success"])),
                       "goals": int(new["success"].size), "max final error difference m": final,
                       "agree": same_ok and final <= 1e-6},
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.same_results", description=__doc__.split("\n\n")[0])
    ap.add_argument("--revision", default="HEAD", help="git revision to compare the working tree against")
    ap.add_argument("--goals", type=int, default=4, help="goals per orientation of the generated set")
    ap.add_argument("--envs", type=int, default=8)
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--length", type=int, default=20, help="steps per training episode")
    ap.add_argument("--eval-goals", type=int, default=32)
    args = ap.parse_args(argv)
    sha = _git("rev-parse", "--short", args.revision)
    print(f"# benchmarks/same_results.py: the working tree against {args.revision} = {sha}", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        old_tree = Path(tmp) / "old"
        _git("worktree", "add", "--detach", str(old_tree), sha)
        try:
            old = run_tree(old_tree, Path(tmp) / "old.npz", args)
        finally:
            _git("worktree", "remove", "--force", str(old_tree))
        new = run_tree(ROOT, Path(tmp) / "new.npz", args)
    res = compare(new, old)
    print(json.dumps(res, indent=1))
    agree = all(r["agree"] for r in res.values())
    print("the same results" if agree else "RESULTS DIFFER")
    return 0 if agree else 1


if __name__ == "__main__":
    raise SystemExit(main())
