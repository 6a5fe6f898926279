"""Rebuild everything the paper's tables need, from scratch: ``python -m mjx_dlo.reproduce``.

1. **Goal sets**: the six test sets and the validation set, generated with the simulator into the artifact
   folder (``--root``, default the shipped ``mjx_dlo/pretrained``).
2. **Training**: every agent the tables need, for every seed, with a fixed transition budget (by default the
   paper's 0.96 M transitions per bar agent: ``budget=fast``, 240 environments x 40 episodes x 100 steps;
   Agent_o the paper's 32 x 60 x 100). Each job is one ``python train.py`` run in ``--out/<slot>/s<seed>``,
   started with ``resume=true``: a job stopped half way goes on from its last checkpoint, a finished one is
   skipped. In a ``--root`` folder of one's own, an agent it already holds (exported with the same config, on
   the same scene) is kept even when its run folder is gone, as in a fresh clone of a repository that holds
   that folder; the shipped folder is rebuilt from scratch. ``--launcher joblib`` (or ``submitit`` for a
   SLURM cluster, with ``hydra-submitit-launcher`` installed) runs the seeds of each agent as one Hydra
   multirun instead.
3. **Validation curves**: every checkpoint of every run is evaluated on the validation set (``val``): success
   at 5 cm (3 degrees for Agent_o) against transitions.
4. **Export**: the final actors, their config, training log and validation curve go to ``<root>/agents``, and
   ``<root>/manifest.json`` records every file's SHA-256 with the simulator version and the scene hash.
5. **Tables**: ``eval.py`` on the exported agents, every seed (``--report`` writes them into docs/RESULTS.md),
   and the learning-curve figure.

It prints the plan and the expected CPU time first. Stopped anywhere, rerun the same command: every step
skips what is done. Recipes are fixed before the tables are made; nothing here looks at a test set to choose
one (the validation set is for that).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import shlex
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from mjx_dlo import artifacts
from mjx_dlo.envs import goals as goals_lib
from mjx_dlo.sim.scene import mesh_overrides, variant_args

#: The agents of Tables I, II and III: slot -> train.py overrides.
JOBS = {
    "position:max": ["agent=position", "reward=max", "budget=fast"],
    "position:mean": ["agent=position", "reward=mean", "budget=fast"],
    "position:sum": ["agent=position", "reward=sum", "budget=fast"],
    "ac3": ["agent=ac3", "budget=fast"],
    "ac6": ["agent=ac6", "budget=fast"],
    "orientation": ["agent=orientation"],
    "orientation:one_shot": ["agent=orientation", "one_shot=true"],
}
#: The order jobs run in: what Table II needs first.
ORDER = artifacts.SLOTS
#: CPU seconds per 1,000 transitions on the 2-core dev machine (bar agents: the training loop of budget=fast,
#: 0.96 M transitions in about 23 minutes with the machine otherwise idle; Agent_o: no bar physics).
SECONDS_PER_1K = {"position": 1.45, "ac3": 1.45, "ac6": 1.6, "orientation": 0.15}
#: How much slower a bar agent trains on another mesh than on the default one, measured on the same machine,
#: by :func:`mesh_key` (``2x17`` is ``paper``, ``4x65`` is ``fine``): the ``seconds`` of each agent's
#: ``metrics.csv`` (the authors' mesh, worked tet by tet, took 2,250-3,120 s a bar agent against the default's
#: 1,400-2,070 s; ``3x33``: Agent_p seeds 0-2 in 4,625, 6,419 and 5,916 s against the default's 1,404 s, AC6
#: seeds 0-2 in 5,661, 4,764 and 6,810 s against 2,143 s, AC3 seeds 0-2 in 5,762, 5,973 and 8,159 s against
#: 1,720-3,271 s, the last beside an evaluation that shared the two cores: the largest ratio of the other runs
#: plans), or, where no whole run was made, Agent_p's vector steps 21-70 (240 environments, seed 0), past the
#: first 20, which move every bar from home (``fine``: 95.3 s per 1,000 transitions against the default's 1.45;
#: on ``3x33`` steps 21-80 ran at 0.6x its whole run's rate, so this overstates). A mesh that is not listed has no
#: measured rate.
MESH_COST = {"2x17": 1.0, "authors": 1.55, "3x33": 4.6, "4x65": 66.0}
#: The same for the steps that only simulate (goal sets, validation curves, the tables), from the seconds to
#: generate the ``seen`` set: 63 s on the default mesh and 61 s on the authors', compiling included (about 35 s);
#: 212 s on ``3x33``; about 2,800 s on ``fine``, about 200 s of it compiling.
SIM_COST = {"2x17": 1.0, "authors": 1.0, "3x33": 3.4, "4x65": 90.0}
#: Expected seconds of the other steps (generating the seven goal sets; a validation point; the tables).
GOALS_SECONDS, CURVE_POINT_SECONDS, TABLES_SECONDS = 150, 8, 900
#: The eval.py tables made at the end.
EVAL_ARGS = ["--compare", "ac3", "ac6", "multiac6", "multiac6-oneshot", "multiac6*",
             "--rewards", "max", "mean", "sum", "--orientation"]
ROOT = Path(__file__).resolve().parents[1]


@dataclasses.dataclass(frozen=True)
class Job:
    """One training run: an agent slot and a seed, in ``folder``."""

    slot: str
    seed: int
    folder: Path
    overrides: tuple[str, ...]

    @property
    def mode(self) -> str:
        return self.slot.split(":")[0]

    def command(self) -> list[str]:
        return ["python", "-m", "mjx_dlo.train", *self.overrides, f"seed={self.seed}", f"out={self.folder}",
                "resume=true", "progress=false", "tensorboard=false"]


def jobs(slots, seeds, out: Path, train_args=()) -> list[Job]:
    """The training jobs, in :data:`ORDER`, seed by seed."""
    unknown = [s for s in slots if s not in JOBS]
    if unknown:
        raise ValueError(f"unknown agents {unknown}; choose from {list(JOBS)}")
    ordered = [s for s in ORDER if s in slots]
    return [Job(s, int(k), Path(out) / artifacts.slot_dir(s) / f"s{k}", (*JOBS[s], *train_args))
            for s in ordered for k in seeds]


def run_config(job: Job) -> dict:
    """The composed Hydra config of a job (what train.py would run)."""
    from hydra import compose, initialize_config_dir

    from mjx_dlo import train as train_cli  # registers the structured schema

    with initialize_config_dir(config_dir=str(train_cli.CONF), version_base=None):
        cfg = compose("config", overrides=[o for o in job.command()[3:] if not o.startswith("out=")])
    return dict(cfg)


def transitions(cfg: dict) -> int:
    return int(cfg["num_envs"]) * int(cfg["episodes"]) * int(cfg["episode_length"] or 300)


def done(job: Job, cfg: dict) -> bool:
    """Whether the job's run folder holds its final checkpoint."""
    from mjx_dlo.ddpg import checkpoint as ckpt

    found = ckpt.checkpoints(job.folder / "checkpoints")
    if not found:
        return False
    try:
        meta = ckpt.read_meta(found[-1])
    except ckpt.CheckpointError:
        return False
    return int(meta["steps"]) >= int(cfg["episodes"]) * int(cfg["episode_length"] or 300)


#: Config keys that say where and how a run is logged, not what it trains.
BOOKKEEPING = ("out", "resume", "progress", "tensorboard")


def exported(job: Job, cfg: dict, root: Path, scene_hash: str) -> bool:
    """Whether ``root`` already ships the job's final agent, trained with the same config on the same scene
    (its run folder may be gone: a fresh clone of a repository holding the artifact folder)."""
    rel = artifacts.agent_path(job.slot, job.seed, root).relative_to(root).as_posix()
    try:
        man = artifacts.verify(root, scene_hash=scene_hash, paths=[rel])
        meta = json.loads((Path(root) / rel / "meta.json").read_text())
    except (artifacts.ArtifactError, OSError, ValueError):
        return False
    if not any(k.startswith(rel + "/") for k in man.get("files", {})) or not (Path(root) / rel / "curve.csv").is_file():
        return False
    final = int(cfg["episodes"]) * int(cfg["episode_length"] or 300)
    same = all(str(v) == str(cfg.get(k)) for k, v in meta.get("config", {}).items() if k not in BOOKKEEPING)
    return same and int(meta.get("steps", -1)) >= final


def mesh_key(mesh: str) -> str:
    """The key of ``mesh`` in :data:`MESH_COST` and :data:`SIM_COST`: ``authors``, or ``NxL`` of the mesh it
    resolves to (``fine`` and ``4x65`` are the same bar, ``4x65``). Raises ValueError for an unknown mesh."""
    o = mesh_overrides(mesh)
    return "authors" if o["end_centres"] else f"{o['section_nodes']}x{o['layers']}"


def plan(todo: list[Job], cfgs: dict, goal_sets_missing: list[str], curves: int,
         mesh: str = "paper") -> tuple[str, float | None]:
    """The plan's text and its expected CPU seconds on the 2-core dev machine (None on a mesh of no measured
    rate, :data:`MESH_COST` and :data:`SIM_COST`)."""
    lines, total = [], 0.0
    key = mesh_key(mesh)
    cost, sim_cost = MESH_COST.get(key), SIM_COST.get(key)
    known, unmeasured = sim_cost is not None, f"no measured rate on mesh {mesh}"
    if goal_sets_missing:
        when = _about(GOALS_SECONDS * sim_cost) if known else unmeasured
        lines.append(f"generate goal sets: {', '.join(goal_sets_missing)} ({when})")
        total += GOALS_SECONDS * (sim_cost or 0.0)
    for j in todo:
        t = transitions(cfgs[j])
        factor = 1.0 if j.mode == "orientation" else cost  # Agent_o moves no bar
        if factor is None:
            known, when = False, unmeasured
        else:
            s = SECONDS_PER_1K[j.mode] * factor * t / 1000
            total, when = total + s, _about(s)
        lines.append(f"train {j.slot} seed {j.seed}: {t:,} transitions, {when} -> {j.folder}  "
                     f"({shlex.join(j.command())})")
    total += (curves * CURVE_POINT_SECONDS + TABLES_SECONDS) * (sim_cost or 0.0)
    lines.append(f"validation curves: {curves} checkpoints; export to the artifact folder; tables (eval.py)")
    return "\n".join(lines), total if known else None


def _about(seconds: float) -> str:
    """A duration for the plan: under a minute, minutes up to 2 h, hours beyond."""
    if seconds < 30:
        return "under 1 min"
    return f"about {seconds / 60:.0f} min" if seconds < 7200 else f"about {seconds / 3600:.0f} h"


def val_n_per_zeta(n_per_zeta: int) -> int:
    """Goals per orientation of the validation set beside test sets of ``n_per_zeta``: the standard
    :data:`~mjx_dlo.envs.goals.VAL_N_PER_ZETA` unless the test sets are smaller (a trial run), then a quarter."""
    if n_per_zeta >= goals_lib.VAL_N_PER_ZETA:
        return goals_lib.VAL_N_PER_ZETA
    return max(1, n_per_zeta // 4)


def set_size(name: str, n_per_zeta: int) -> int:
    """Goals per orientation of set ``name`` in a run whose test sets have ``n_per_zeta``."""
    return val_n_per_zeta(n_per_zeta) if name == "val" else n_per_zeta


def missing_goal_sets(folder: Path, model, n_per_zeta: int) -> list[str]:
    out = []
    for name in goals_lib.SETS:
        n = set_size(name, n_per_zeta)
        if not goals_lib.set_path(name, model, 0, n, "paths", folder).is_file():
            out.append(name)
    return out


def make_goal_sets(folder: Path, model, n_per_zeta: int, progress: bool) -> None:
    for name in missing_goal_sets(folder, model, n_per_zeta):
        goals_lib.load_or_generate(model, name, n_per_zeta=set_size(name, n_per_zeta), folder=folder, progress=progress)


def train(job: Job, log=print) -> None:
    """Run one job (``python train.py ... resume=true``); RuntimeError when it fails."""
    log(f"training {job.slot} seed {job.seed}: {shlex.join(job.command())}")
    job.folder.mkdir(parents=True, exist_ok=True)
    with open(job.folder / "train.log", "a") as f:
        r = subprocess.run([sys.executable, *job.command()[1:]], stdout=f, stderr=subprocess.STDOUT)
    if r.returncode != 0:
        raise RuntimeError(f"{shlex.join(job.command())} failed with exit status {r.returncode} "
                           f"(log: {job.folder / 'train.log'})")


def multirun_commands(todo: list[Job], launcher: str, n_jobs: int) -> list[list[str]]:
    """One Hydra multirun per agent slot, its seeds swept (``seed=0,1,2``), each seed's run in its folder."""
    by_slot: dict = {}
    for j in todo:
        by_slot.setdefault(j.slot, []).append(j)
    cmds = []
    for js in by_slot.values():
        base = js[0]
        out = str(base.folder.parent / "s${seed}")
        extra = [f"hydra.launcher.n_jobs={n_jobs}"] if launcher == "joblib" else []
        cmds.append(["python", "-m", "mjx_dlo.train", "--multirun", f"hydra/launcher={launcher}", *extra,
                     *base.overrides, f"seed={','.join(str(j.seed) for j in js)}", f"out={out}", "resume=true",
                     "progress=false", "tensorboard=false"])
    return cmds


def curve(job: Job, model, n_per_zeta_val: int, goal_folder: Path, steps: int = 30) -> Path:
    """Success on the validation set of every checkpoint of ``job`` -> ``<folder>/curve.csv`` (skipped when it
    is newer than the last checkpoint, or when there are no checkpoints: an exported agent's curve)."""
    from mjx_dlo import envs as env_lib
    from mjx_dlo.ddpg import checkpoint as ckpt

    path = job.folder / "curve.csv"
    found = ckpt.checkpoints(job.folder / "checkpoints")
    if path.is_file() and (not found or path.stat().st_mtime >= ckpt.saved_at(found[-1])):
        return path  # up to date, or an exported agent's (its checkpoints are not shipped)
    if not found:
        raise ValueError(f"{job.folder} has no checkpoint to score")
    one_shot = job.slot == "orientation:one_shot"
    gs = goals_lib.load_or_generate(model, "val", n_per_zeta=n_per_zeta_val, folder=goal_folder, progress=False)
    env = env_lib.make(job.mode, goals=gs, model=model, one_shot=one_shot, progress=False)
    n_steps = (1 if one_shot else env.episode_length) if job.mode == "orientation" else steps
    from mjx_dlo.evaluate import episodes, metrics

    rows, nets = [], None
    for ck in found:
        meta = ckpt.read_meta(ck)
        policy = ckpt.load_policy(ck)
        nets = nets or policy.networks  # one act function for every checkpoint: one compiled rollout
        ep = episodes.run_episodes(env, nets.act, policy.params, np.arange(len(env.goals)), steps=n_steps,
                                   stop=env.delta, batch=256)
        final, ok, _ = ep.outcome(env.delta, "reward")
        s = metrics.summarize(final, ok, scale=1.0)
        rows.append({"transitions": int(meta["steps"]) * int(meta["config"]["num_envs"]),
                     "episodes": int(meta["steps"]) // int(meta["env"]["episode_length"]),
                     "success": s["sr"], "mean_error": s["ae"], "n": s["n"]})
    tmp = path.with_suffix(".tmp")
    with open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    tmp.replace(path)
    return path


#: The training settings :func:`score` reports beside each run's validation success (what a recipe varies).
RECIPE_FIELDS = ("num_envs", "episode_length", "episodes", "updates_per_step", "batch_size")


def score(folders, model, n_per_zeta_val: int, goal_folder: Path, last: int = 3) -> list[dict]:
    """Validation success of run folders or exported agents (their learning curves, :func:`curve`, ``curve.csv``):
    rows {run, the :data:`RECIPE_FIELDS`, transitions, final (the last checkpoint's success), last_mean (the mean
    over the ``last`` checkpoints), best}, for choosing a recipe on ``val``, never on the test sets."""
    from omegaconf import OmegaConf

    rows = []
    for folder in map(Path, folders):
        cfg_path = folder / "config.yaml"
        if not cfg_path.is_file():
            raise ValueError(f"{folder} is not a training run folder (no config.yaml)")
        cfg = OmegaConf.to_container(OmegaConf.load(cfg_path))
        mode = cfg["mode"]
        slot = ("orientation:one_shot" if cfg.get("one_shot") else "orientation") if mode == "orientation" else (
            f"position:{cfg.get('reward', 'max')}" if mode == "position" else mode)
        with open(curve(Job(slot, int(cfg.get("seed", 0)), folder, ()), model, n_per_zeta_val, goal_folder)) as f:
            pts = list(csv.DictReader(f))
        if not pts:
            raise ValueError(f"{folder} has no checkpoint to score")
        sr = np.array([float(p["success"]) for p in pts])
        rows.append({"run": str(folder), **{k: cfg.get(k) for k in RECIPE_FIELDS},
                     "transitions": int(pts[-1]["transitions"]), "final": float(sr[-1]),
                     "last_mean": float(sr[-last:].mean()), "best": float(sr.max())})
    return rows


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m mjx_dlo.reproduce", description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--agents", nargs="+", default=list(ORDER), metavar="SLOT",
                    help=f"agents to train (default all: {' '.join(ORDER)})")
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2], help="training seeds (default 0 1 2)")
    ap.add_argument("--out", default="outputs/reproduce", help="run folders (default outputs/reproduce)")
    ap.add_argument("--root", default=str(artifacts.ROOT), help="artifact folder for goal sets and agents "
                                                                "(default the shipped mjx_dlo/pretrained)")
    ap.add_argument("--train-args", default="", help="extra train.py overrides for every job, e.g. "
                                                     "'episodes=10' (a smaller budget)")
    ap.add_argument("--mesh", default="paper", help="the bar's mesh of every job and table (train.py mesh=...)")
    ap.add_argument("--attachment", default="top", help="how the gripper holds the bar: top or authors")
    ap.add_argument("--n-per-zeta", type=int, default=125, help="goals per orientation of the test sets (x 8)")
    ap.add_argument("--launcher", choices=("none", "joblib", "submitit_slurm", "submitit_local"), default="none",
                    help="none: one train.py run per job, in turn; otherwise one Hydra multirun per agent")
    ap.add_argument("--n-jobs", type=int, default=1, help="parallel jobs of the joblib launcher")
    ap.add_argument("--max-jobs", type=int, help="train at most this many jobs, export what is done, then stop "
                                                 "(rerun to go on; 0: only export the finished runs)")
    ap.add_argument("--eval-args", default="", help="extra eval.py arguments, e.g. '--goals-per-set 50'")
    ap.add_argument("--report", nargs="?", const="docs/RESULTS.md", metavar="PATH",
                    help="write the tables into PATH (default docs/RESULTS.md)")
    ap.add_argument("--dry-run", action="store_true", help="print the plan and stop")
    ap.add_argument("--score", nargs="+", metavar="RUN", help="only score these run folders on val (their learning "
                                                                "curves) and compare their recipes")
    ap.add_argument("--no-progress", action="store_true")
    return ap


def main(argv: list[str] | None = None) -> int:
    from mjx_dlo import sim

    args = build_parser().parse_args(argv)
    root, out = Path(args.root), Path(args.out)
    if args.score:
        n_val = val_n_per_zeta(args.n_per_zeta)
        try:
            rows = score(args.score, sim.load(mesh=args.mesh, attachment=args.attachment), n_val, root / "goals")
        except (ValueError, OSError) as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        print("| run | " + " | ".join(RECIPE_FIELDS) + " | transitions | val SR final | mean of last 3 | best |")
        print("|---" * (len(RECIPE_FIELDS) + 5) + "|")
        for r in rows:
            print(f"| {r['run']} | " + " | ".join(str(r[k]) for k in RECIPE_FIELDS)
                  + f" | {r['transitions']:,} | {r['final']:.3f} | {r['last_mean']:.3f} | {r['best']:.3f} |")
        return 0
    scene_args = variant_args(args.mesh, args.attachment)
    try:
        todo_all = jobs(args.agents, args.seeds, out, [*scene_args, *shlex.split(args.train_args)])
        model = sim.load(mesh=args.mesh, attachment=args.attachment)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if scene_args and root.resolve() == artifacts.ROOT.resolve():
        print(f"error: the shipped artifacts ({root}) are the default scene's: pass --root (and --out) for the "
              f"{' '.join(scene_args)} scene's", file=sys.stderr)
        return 2
    goal_folder = root / "goals"
    cfgs = {j: run_config(j) for j in todo_all}
    own_root = root.resolve() != artifacts.ROOT.resolve()  # the shipped folder is rebuilt from scratch
    shipped = {j for j in todo_all if own_root and not done(j, cfgs[j])
               and exported(j, cfgs[j], root, model.scene_hash)}
    todo = [j for j in todo_all if not done(j, cfgs[j]) and j not in shipped]
    n_val = val_n_per_zeta(args.n_per_zeta)
    points = sum(int(c["episodes"]) // max(1, int(c["checkpoint_every"])) + 1 for c in cfgs.values())
    text, seconds = plan(todo, cfgs, missing_goal_sets(goal_folder, model, args.n_per_zeta), points, args.mesh)
    done_jobs = len(todo_all) - len(todo)
    expected = f"about {seconds / 3600:.1f} h" if seconds is not None else f"unknown on mesh {args.mesh}"
    print(f"plan ({done_jobs} of {len(todo_all)} trainings already done; expected CPU time on a 2-core machine: "
          f"{expected}):\n{text}", flush=True)
    if args.dry_run:
        if args.launcher != "none":
            for c in multirun_commands(todo, args.launcher, args.n_jobs):
                print(shlex.join(c))
        return 0
    t0 = time.perf_counter()
    make_goal_sets(goal_folder, model, args.n_per_zeta, not args.no_progress)
    try:
        if args.launcher != "none":
            for c in multirun_commands(todo, args.launcher, args.n_jobs):
                print(f"multirun: {shlex.join(c)}", flush=True)
                r = subprocess.run([sys.executable, *c[1:]])
                if r.returncode != 0:
                    raise RuntimeError(f"{shlex.join(c)} failed with exit status {r.returncode}")
        trained = 0
        for j in todo_all:
            if j in shipped:
                continue  # exported before, its run folder gone: nothing to train or export
            if not done(j, cfgs[j]):
                if args.max_jobs is not None and trained >= args.max_jobs:
                    continue
                train(j)
                trained += 1
                if not done(j, cfgs[j]):
                    raise RuntimeError(f"{j.slot} seed {j.seed} did not finish (see {j.folder})")
            artifacts.export_agent(j.folder, j.slot, j.seed, root, curve(j, model, n_val, goal_folder))
            # after each job: what is done is committable
            artifacts.write_manifest(root, model.scene_hash, {"scene_args": scene_args})
    except RuntimeError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    artifacts.write_manifest(root, model.scene_hash, {"scene_args": scene_args})
    left = [j for j in todo_all if not done(j, cfgs[j]) and j not in shipped]
    if left:
        print(f"stopped with {len(left)} training job(s) left (--max-jobs {args.max_jobs}); the finished ones are "
              f"exported to {root / 'agents'}: rerun to go on")
        return 3
    print(f"exported {len(todo_all)} agents to {root / 'agents'}; manifest {root / artifacts.MANIFEST}")
    fig = artifacts.curves_figure(root, ROOT / "docs" / "figures" / "learning_curves.png" if args.report else
                        out / "learning_curves.png")
    if fig:
        print(f"learning curves: {fig}")
    from mjx_dlo.evaluate import cli

    eval_args = _available(EVAL_ARGS, set(args.agents))
    if not eval_args:
        print(f"no table needs only {' '.join(args.agents)}: train the rest of a table's agents to make it")
        return 0
    eval_args += ["--artifacts", str(root), "--seeds", *map(str, args.seeds), "--n-per-zeta", str(args.n_per_zeta),
                  "--mesh", args.mesh, "--attachment", args.attachment]
    if goal_folder.resolve() != goals_lib.SHIPPED.resolve():
        eval_args += ["--goal-folder", str(goal_folder)]
    eval_args += shlex.split(args.eval_args) + (["--report", args.report] if args.report else [])
    eval_args += ["--out", str(out / "eval")] + (["--no-progress"] if args.no_progress else [])
    print(f"tables: {shlex.join(['python', 'eval.py', *eval_args])}", flush=True)
    status = cli.main(eval_args)
    print(f"reproduce finished in {(time.perf_counter() - t0) / 60:.1f} min")
    return status


def _available(eval_args: list[str], slots: set[str]) -> list[str]:
    """The eval.py arguments restricted to the tables whose agents were trained."""
    from mjx_dlo.evaluate import agents as agents_lib

    compare = [a for a in eval_args[1:eval_args.index("--rewards")] if set(agents_lib.NEEDS[a]) <= slots]
    rewards = [r for r in eval_args[eval_args.index("--rewards") + 1:eval_args.index("--orientation")]
               if f"position:{r}" in slots]
    out = (["--compare", *compare] if compare else []) + (["--rewards", *rewards] if rewards else [])
    return out + (["--orientation"] if {"orientation", "orientation:one_shot"} <= slots else [])  # both kinds


if __name__ == "__main__":
    raise SystemExit(main())
