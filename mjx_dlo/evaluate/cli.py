"""``python eval.py``: the paper's tables measured on our simulator (see :func:`main` and ``--help``)."""

from __future__ import annotations

import argparse
import datetime
import shlex
import sys
from pathlib import Path

import numpy as np

from mjx_dlo.envs import rewards
from mjx_dlo.evaluate import agents as agents_lib
from mjx_dlo.evaluate import runs as runs_lib

EXAMPLES = """examples:
  python eval.py --compare ac3 ac6 multiac6 multiac6-oracle  # Table II from the shipped agents, every seed
  python eval.py --compare multiac6 --outputs outputs      # the newest of your own runs in outputs/<agent>/
  python eval.py --rewards max mean sum dtw                # Table I: Agent_p trained with each reward
  python eval.py --orientation                             # Table III: Agent_o alone
  python eval.py --robustness                              # MultiAC6 on the paper's bar variants, zeta error
  python eval.py --compare multiac6 --backend jax mujoco   # MuJoCo's C engine stepping the bar
  python eval.py --compare ac3 ac6 multiac6 --mesh 3x33 --transfer  # the default bar's agents on a finer bar
  python eval.py --compare multiac6 --runs position=outputs/position/RUN orientation=outputs/orientation/RUN
  python eval.py --compare multiac6 multiac6-oracle --goals-per-set 50 --report    # a quick look, into docs/RESULTS.md
"""


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python eval.py", description="The paper's tables measured on our simulator.",
                                 epilog=EXAMPLES, formatter_class=argparse.RawDescriptionHelpFormatter)
    what = ap.add_argument_group("what to evaluate")
    what.add_argument("--compare", nargs="+", metavar="AGENT",
                      help=f"Table II: agents among {', '.join(agents_lib.AGENTS)} (multiac6-oracle: multiac6*, "
                           "no quoting needed)")
    what.add_argument("--rewards", nargs="+", metavar="REWARD",
                      help=f"Table I: MultiAC6* with Agent_p trained with each reward ({', '.join(rewards.NAMES)})")
    what.add_argument("--orientation", action="store_true", help="Table III: Agent_o alone (1 and 3 steps)")
    what.add_argument("--robustness", action="store_true",
                      help="MultiAC6 on the paper's bar variants without retraining; SR against the zeta error")
    runs = ap.add_argument_group("trained runs")
    runs.add_argument("--runs", nargs="+", metavar="SLOT=PATH", default=[],
                      help="use these runs: slots position[:REWARD], orientation[:one_shot], ac3, ac6 (one seed; "
                           "default: the agents that ship with mjx_dlo, every shipped seed)")
    runs.add_argument("--outputs", help="use the newest matching run folders under this folder (e.g. outputs) "
                                        "instead of the shipped agents")
    runs.add_argument("--seeds", nargs="+", type=int, help="shipped seeds to evaluate (default all)")
    runs.add_argument("--artifacts", help="folder of shipped agents (default the package's mjx_dlo/pretrained)")
    runs.add_argument("--transfer", action="store_true",
                      help="evaluate agents trained on another scene (by default the shipped agents of the default "
                           "bar) on the --mesh / --attachment scene without retraining; goal sets are generated on "
                           "the evaluated scene")
    runs.add_argument("--train-missing", action="store_true", help="train missing runs with python train.py first")
    runs.add_argument("--train-args", default="", help="extra train.py overrides for --train-missing, e.g. "
                                                       "'num_envs=64 episodes=20'")
    how = ap.add_argument_group("how")
    how.add_argument("--backend", nargs="+", choices=agents_lib.BACKENDS, default=["jax"],
                     help="engine stepping the bar: jax (training's) and / or mujoco (MuJoCo's C engine)")
    how.add_argument("--goals-per-set", type=int, metavar="N", help="evaluate N goals of each set (default all)")
    how.add_argument("--n-per-zeta", type=int, default=125, help="goals per orientation of generated sets (x 8)")
    how.add_argument("--goal-seed", type=int, default=0, help="seed of the generated goal sets")
    how.add_argument("--goal-folder", help="goal-set folder (default the --artifacts folder's goals/, else "
                                           "$MJX_DLO_CACHE/goals); one in an artifact folder, e.g. "
                                           "artifacts/3x33/goals, is checked against its manifest")
    how.add_argument("--sets", nargs="+", choices=agents_lib.SET_NAMES, default=list(agents_lib.SET_NAMES))
    how.add_argument("--steps", type=int, default=30, help="control steps per test episode (the paper: 30)")
    how.add_argument("--deltas", nargs="+", type=float, default=[5.0, 3.0], help="success thresholds, cm")
    how.add_argument("--success", choices=("max", "reward"), default="max",
                     help="success metric: max (the paper: largest feature-point error) or reward (the authors' "
                          "code: the agent's reward metric)")
    how.add_argument("--ac-sets", choices=("paper", "flat"), default="paper",
                     help="AC3 / AC6 test sets: paper (the MultiAC6 sets) or flat (zeta = 0, the authors' code)")
    how.add_argument("--variants", nargs="+", metavar="BAR", help="robustness bars, e.g. M1-0.8 M5 (default all)")
    how.add_argument("--robust-set", choices=agents_lib.SET_NAMES, default="seen", help="robustness test set")
    how.add_argument("--robust-n-per-zeta", type=int, default=3, help="goals per orientation on each bar variant")
    how.add_argument("--zeta-errors", nargs="+", type=float, default=[0.0, 2.0, 5.0, 10.0],
                     help="zeta errors (degrees) of the SR-against-zeta-error sweep")
    how.add_argument("--mujoco-timestep", type=float, default=0.5, help="MuJoCo C engine timestep, s")
    how.add_argument("--mesh", default="paper",
                     help="the bar's mesh of the scene evaluated on (sim.load(mesh=...)): paper, fine, converged, "
                          "authors, or NxL; the agents must have been trained on the same scene (or pass --transfer)")
    how.add_argument("--attachment", default="top", help="how the gripper holds the bar: top or authors")
    how.add_argument("--batch", type=int, default=256, help="episodes per jitted call")
    how.add_argument("--chunk", type=int, default=64, help="bars settled at once within a batch (env.step_batch)")
    out = ap.add_argument_group("output")
    out.add_argument("--out", help="output folder (default outputs/eval/<date-time>)")
    out.add_argument("--report", nargs="?", const="docs/RESULTS.md", metavar="PATH",
                     help="write the tables, figures and the paper's numbers into PATH (default docs/RESULTS.md)")
    out.add_argument("--no-pictures", action="store_true", help="skip the episode frame strip / video / 3D plot")
    out.add_argument("--no-progress", action="store_true", help="no progress bars")
    return ap


def needed_slots(args) -> list[str]:
    """The trained runs the requested tables need."""
    slots = []
    for a in args.compare or []:
        slots += agents_lib.NEEDS[a]
    slots += [f"position:{r}" for r in args.rewards or []]
    if args.orientation:
        slots += ["orientation:one_shot", "orientation"]
    if args.robustness:
        slots += agents_lib.NEEDS["multiac6"]
    return list(dict.fromkeys(slots))


def check_args(ap: argparse.ArgumentParser, args) -> None:
    if not (args.compare or args.rewards or args.orientation or args.robustness):
        ap.error("nothing to evaluate: pass --compare, --rewards, --orientation and / or --robustness")
    if args.compare:
        args.compare = list(dict.fromkeys(agents_lib.ALIASES.get(a, a) for a in args.compare))
    for a in args.compare or []:
        if a not in agents_lib.AGENTS:
            ap.error(f"unknown agent {a!r} for --compare; choose from {', '.join(agents_lib.AGENTS)}")
    for r in args.rewards or []:
        if r not in rewards.NAMES:
            ap.error(f"unknown reward {r!r} for --rewards; choose from {', '.join(rewards.NAMES)}")
    if args.goals_per_set is not None and args.goals_per_set < 1:
        ap.error("--goals-per-set must be positive")
    if min(args.n_per_zeta, args.robust_n_per_zeta, args.steps, args.batch, args.chunk) < 1:
        ap.error("--n-per-zeta, --robust-n-per-zeta, --steps, --batch and --chunk must be positive")
    if min(args.deltas) <= 0:
        ap.error("--deltas must be positive (cm)")
    if args.train_missing and not args.outputs:
        ap.error("--train-missing trains into --outputs: pass --outputs DIR too")
    from mjx_dlo.sim.scene import ATTACHMENTS, mesh_overrides

    try:
        mesh_overrides(args.mesh)
    except ValueError as e:
        ap.error(f"--mesh: {e}")
    if args.attachment not in ATTACHMENTS:
        ap.error(f"--attachment must be one of {', '.join(ATTACHMENTS)}, got {args.attachment!r}")


class Run:
    """One ``eval.py`` invocation: the loaded runs, the scene's test suite, the tables made."""

    def __init__(self, args, argv: list[str], model=None):
        from mjx_dlo import sim

        self.args, self.argv = args, argv
        self.command = shlex.join(["python", "eval.py", *argv])
        self.progress = not args.no_progress
        stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
        self.out = Path(args.out) if args.out else Path("outputs") / "eval" / stamp
        self.trained: dict[str, dict] = {}  # slot -> {seed: Trained}
        self.tables: list = []
        self.pictures: dict = {}
        self.notes: list[str] = []
        self.chained: list = []
        self.model = model if model is not None else sim.load()
        self.suite = self._suite(self.model, args.n_per_zeta, args.sets, goal_folder(args))
        self.opts = {b: agents_lib.Options(steps=args.steps, stop=min(args.deltas) / 100.0, backend=b,
                                           mujoco_timestep=args.mujoco_timestep, ac_sets=args.ac_sets,
                                           batch=args.batch, chunk=args.chunk, progress=self.progress)
                     for b in args.backend}

    def _suite(self, model, n_per_zeta, sets, folder=None):
        a = self.args
        return agents_lib.Suite(model, n_per_zeta=n_per_zeta, goals_per_set=a.goals_per_set, seed=a.goal_seed,
                                folder=folder or a.goal_folder, sets=sets, progress=self.progress)

    def log(self, msg: str) -> None:
        print(msg, flush=True)

    # ------------------------------------------------------------------ tables
    def compare(self) -> None:
        from mjx_dlo.evaluate import claims, tables

        results = {}
        # the pictures show one episode of the first of these agents evaluated on the JAX engine
        shown = next(a for a in (*agents_lib.AGENTS[2:], "ac6", "ac3") if a in self.args.compare)
        for i, agent in enumerate(self.args.compare):
            for b, opts in self.opts.items():
                for k, trained in enumerate(self.sets(agents_lib.NEEDS[agent])):
                    keep = agent == shown and b == "jax" and k == 0 and not self.args.no_pictures
                    eps = agents_lib.run_agent(agent, trained, self.suite, opts=opts, keep_first=keep)
                    for s, ep in eps.items():
                        results.setdefault((agent, b), {}).setdefault(s, []).append(ep)
                    if keep:
                        self._keep_picture(agent, eps)
                    if agent == "multiac6" and b == "jax":
                        self.chained += list(eps.values())
            # free this agent's programs (thousands of memory mappings each on a fine bar: episodes.release)
            # unless a later agent runs the same policies
            later = {slot for a in self.args.compare[i + 1:] for slot in agents_lib.NEEDS[a]}
            if not later & set(agents_lib.NEEDS[agent]):
                self.suite.release()
        notes = [self._subsample_note(self.suite)]
        if self.transferred():
            notes.append(f"Agents trained on {trained_scenes(self.trained)}, evaluated here without retraining; the "
                         "goal sets generated on this scene.")
        if "mujoco" in self.opts:
            notes.append(f"mujoco: MuJoCo's C engine (timestep {self.args.mujoco_timestep:g} s, settled until the "
                         "fastest vertex moves slower than 1e-4 m/s) stepping the bar; policies trained on the JAX "
                         "engine; episode starts settled on MuJoCo.")
        t = tables.compare_table(results, self.args.deltas, self.args.success, self.args.ac_sets, notes)
        self._emit(t, lambda p: tables.sr_bars(t.rows, tables.agent_label, lambda r: r["agent"], p, t.title))
        base = claims.baseline_table(results, self.args.deltas, self.args.success)
        if base is not None:
            self._emit(base, None)

    def rewards(self) -> None:
        from mjx_dlo.evaluate import tables

        opts = self.opts.get("jax") or next(iter(self.opts.values()))
        results = {}
        for r in self.args.rewards:
            for trained in self.sets([f"position:{r}"]):
                eps = agents_lib.run_agent("multiac6*", trained, self.suite, opts=opts, position_slot=f"position:{r}")
                for s, ep in eps.items():
                    results.setdefault(r, {}).setdefault(s, []).append(ep)
        self.suite.release()
        t = tables.rewards_table(results, self.args.deltas, self.args.success, [self._subsample_note(self.suite)])
        self._emit(t, lambda p: tables.sr_bars(t.rows, tables.reward_label, lambda r: r["reward"], p, t.title))

    def orientation(self) -> None:
        """Table III for each Agent_o: the authors' one-shot one (their Table III) after 1 and 3 queries, and
        the paper's stepped one after 1, 3 and its episode length of steps."""
        from mjx_dlo.evaluate import paper, tables
        from mjx_dlo.evaluate.episodes import run_episodes

        _, index = self.suite.goals("zeta")
        idx = np.concatenate([index[s] for s in self.suite.sets])
        for slot in ("orientation:one_shot", "orientation"):
            if slot not in self.trained:
                continue
            one_shot = runs_lib.one_shot(slot)
            env = self.suite.env("orientation", one_shot=one_shot)
            steps = paper.ORIENTATION_STEPS + (() if one_shot else (int(env.episode_length),))
            eps: dict = {}
            for trained in self.sets([slot]):
                o = trained[slot]
                ep = run_episodes(env, o.policy.networks.act, o.policy.params, idx, steps=max(steps),
                                  stop=float(np.deg2rad(min(paper.ORIENTATION_DEGREES))), batch=self.args.batch,
                                  progress=self.progress, desc="Agent_o")
                start = 0
                for s in self.suite.sets:
                    eps.setdefault(s, []).append(ep.take(np.arange(start, start + len(index[s]))))
                    start += len(index[s])
            self.suite.release()
            t = tables.orientation_table(eps, one_shot, [self._subsample_note(self.suite, episodes=False)], steps)
            self._emit(t, lambda p, t=t, steps=steps: tables.orientation_bars(t.rows, p, steps))

    def robustness(self) -> None:
        from mjx_dlo.evaluate import robustness, tables

        a = self.args
        opts = self.opts.get("jax") or next(iter(self.opts.values()))
        delta = max(a.deltas)
        results = []
        for v in [robustness.TRAINING_BAR, *robustness.select(a.variants)]:
            self.log(f"robustness: bar {v.key} ({v.young_mpa:g} MPa, {v.length:g} m, width {100 * v.width:.2f} cm)")
            model = self.model if v is robustness.TRAINING_BAR else v.model(self.model)
            suite = self._suite(model, a.robust_n_per_zeta, (a.robust_set,))
            eps = [agents_lib.run_agent("multiac6", t, suite, opts=opts)[a.robust_set]
                   for t in self.sets(agents_lib.NEEDS["multiac6"])]
            if v is robustness.TRAINING_BAR:
                self.chained += eps
                trained_bar = suite
            suite.release()
            results.append((v.fields(), eps))
        notes = [f"{a.robust_set} goals, {a.robust_n_per_zeta} per orientation, generated on each bar"
                 + (f", {a.goals_per_set} evaluated" if a.goals_per_set else "") + ".",
                 f"M5 (a cylinder of 6.5 cm diameter) is simulated as a square section of equal area, side "
                 f"{100 * robustness.M5_SQUARE_WIDTH:.2f} cm: the scene's bar is a grid of square section."]
        t = tables.robustness_table(results, delta, a.success, notes)
        self._emit(t, lambda p: tables.robustness_bars(t.rows, p))
        # success rate against the error of zeta (the paper's last figure), on the training bar's robustness goals
        sweep = []
        for err in a.zeta_errors:
            eps = [agents_lib.run_agent("multiac6*", t, trained_bar, opts=opts,
                                        theta_fn=agents_lib.perturbed_zeta(float(np.deg2rad(err)), seed=a.goal_seed))
                   [a.robust_set] for t in self.sets(agents_lib.NEEDS["multiac6*"])]
            sweep.append((err, eps))
        trained_bar.release()
        z = tables.zeta_error_table(sweep, self.chained, delta, a.success, notes=[self._subsample_note(trained_bar)])
        self._emit(z, lambda p: tables.zeta_error_plot(z.rows, p))

    def sets(self, slots) -> list[dict]:
        """One {slot: Trained} per seed that all of ``slots`` have (:func:`seed_sets`)."""
        return seed_sets(self.trained, slots)

    def claims(self) -> None:
        """The paper's claims judged on the tables made (:mod:`mjx_dlo.evaluate.claims`); only for the paper's
        protocol on the JAX engine (a run on other AC sets or engines would replace them with a partial table)."""
        from mjx_dlo.evaluate import claims

        if list(self.args.backend) != ["jax"] or self.args.ac_sets != "paper":
            return
        made = {t.name: t for t in self.tables}
        if {"compare", "rewards", "orientation"} & set(made):
            self._emit(claims.claims_table(made), None)

    # ------------------------------------------------------------------ output
    def _subsample_note(self, suite, episodes: bool = True) -> str:
        _, index = suite.goals("zeta")
        n = {s: len(i) for s, i in index.items()}
        where = "" if suite.folder is None else f", from {Path(suite.folder).as_posix()}"
        text = (f"Goals: {', '.join(f'{s} {k}' for s, k in n.items())} evaluated per set (of "
                f"{8 * suite.n_per_zeta} generated, seed {suite.seed}{where})")
        if not episodes:
            return text + "."
        crit = "max error (the paper)" if self.args.success == "max" else "agent's reward metric (the authors' code)"
        return text + f"; up to {self.args.steps} steps, break on done; success on the {crit}."

    def _emit(self, table, figure) -> None:
        from mjx_dlo.sim.scene import variant_args

        scene = variant_args(self.args.mesh, self.args.attachment)
        # every table and figure says which scene it was measured on, and the agents' scene where that is another
        if scene or self.transferred():
            where = ", ".join(scene) or "the default scene"
            if self.transferred():
                where += f"; agents trained on {trained_scenes(self.trained)}"
            table.title = f"{table.title} ({where})"
        files = table.write(self.out, figure)
        self.tables.append(table)
        print("\n" + table.text(), flush=True)
        print("  -> " + ", ".join(str(f) for f in files.values()), flush=True)

    def _keep_picture(self, agent: str, eps: dict) -> None:
        for s, ep in eps.items():
            if ep.states:
                g, states = next(iter(ep.states.items()))
                self.pictures.update(keep=(agent, s, g, states))
                return

    def write_pictures(self) -> dict:
        """One episode's frame strip (and video) and a 3D plot of its final bar, feature points and goal."""
        if "keep" not in self.pictures:
            return {}
        import jax
        import jax.numpy as jnp

        agent, set_name, g, states = self.pictures["keep"]
        try:
            from mjx_dlo import viz
        except ImportError as e:
            self.notes.append(f"no pictures: mjx_dlo.viz is not available ({e})")
            self.log(self.notes[-1])
            return {}
        from mjx_dlo import sim
        from mjx_dlo.evaluate import tables

        goal = np.asarray(self.suite.goals("zeta")[0].points[g])
        states = jax.tree.map(jnp.asarray, states)
        final = jax.tree.map(lambda a: a[-1], states)
        err = float(np.max(np.linalg.norm(np.asarray(sim.features(self.model, final)) - goal, axis=-1)))
        title = f"{tables.AGENT_TITLES[agent]} on {set_name} goal {g}: max error {100 * err:.1f} cm"
        out = {}
        try:
            frames = viz.render_frames(self.model, states, goal_points=goal)
            viz.save_frame_strip(frames, self.out / "episode_strip.png")
            out["strip"] = self.out / "episode_strip.png"
            out["video"] = viz.save_video(frames, self.out / "episode.mp4")
        except (RuntimeError, OSError, ValueError) as e:
            self.notes.append(f"no rendered frames: {e}")
            self.log(self.notes[-1])
        try:
            out["bar3d"] = viz.plot_bar_3d(self.model, final, goal, self.out / "episode_bar3d.png", title=title)
        except (RuntimeError, OSError, ValueError) as e:
            self.notes.append(f"no 3D plot: {e}")
            self.log(self.notes[-1])
        out["caption"] = f"{title}, {len(np.asarray(states.x))} states"
        self.pictures.update(out)
        print("  -> " + ", ".join(str(v) for k, v in out.items() if k != "caption"), flush=True)
        return out

    def scene_args(self) -> list[str]:
        """The scene options that differ from the default scene's (``["mesh=authors", ...]``; empty on it), and
        ``transfer`` where the agents were trained on another scene."""
        from mjx_dlo.sim.scene import variant_args

        return [*variant_args(self.args.mesh, self.args.attachment), *(["transfer"] * Run.transferred(self))]

    def transferred(self) -> bool:
        """Whether the agents were trained on another scene than the one evaluated (``--transfer``)."""
        return bool(getattr(self.args, "transfer", False))

    def section_name(self, table: str) -> str:
        """The report section a table goes to: one per table, engine set and scene, so that a comparison on
        MuJoCo's C engine, AC3 / AC6 on the authors' zeta = 0 sets, or any table on another scene does not
        replace the JAX one on the paper's sets and scene (``compare``, ``compare-jax-mujoco``,
        ``compare-flat``, ``compare-mesh=authors-attachment=authors``, ...)."""
        name = table
        if table == "compare":
            backends = list(self.args.backend)
            name = table if backends == ["jax"] else f"{table}-{'-'.join(backends)}"
            name = name if self.args.ac_sets == "paper" else f"{name}-flat"
        return "-".join([name, *Run.scene_args(self)])

    def write_report(self, path: str | Path) -> Path:
        from mjx_dlo.evaluate import report

        path = Path(path)
        runs = [t.describe() for by_seed in self.trained.values() for t in by_seed.values()]
        sections = {}
        for t in self.tables:
            figs = {t.title: t.files.get("png")}
            if t.name == "compare" and self.pictures.get("caption"):
                figs[f"frames: {self.pictures['caption']}"] = self.pictures.get("strip")
                figs[f"3D: {self.pictures['caption']}"] = self.pictures.get("bar3d")
            body = t.text() + "".join(f"\n- {n}" for n in self.notes)
            name = self.section_name(t.name)
            sections[name] = report.section(name, body, self.command, runs, figs, path)
        return report.update(path, sections)


def load_trained(args, slots: list[str], given: dict, scene_hash: str) -> dict[str, dict]:
    """The trained policies to evaluate: slot -> {seed: Trained} (seed None for a run given by path).

    ``--outputs DIR``: the newest matching run of each slot under DIR (``--train-missing`` trains the missing
    ones). Otherwise the shipped agents (:mod:`mjx_dlo.artifacts`), every shipped seed (or ``--seeds``); a slot
    given with ``--runs`` replaces the shipped one.
    """
    from mjx_dlo import artifacts

    if args.transfer:  # agents of another scene: checked for integrity, not against the scene evaluated
        scene_hash = None
    if args.outputs:
        from mjx_dlo.sim.scene import variant_args

        scene = [] if args.transfer else variant_args(args.mesh, args.attachment)  # --transfer: --train-args' scene
        train_args = [*scene, *shlex.split(args.train_args)]
        try:
            paths = runs_lib.locate(slots, given, args.outputs, train_args)
        except runs_lib.MissingRun as e:
            if not args.train_missing:
                raise
            runs_lib.train_missing(e.slots, args.outputs, train_args)
            paths = runs_lib.locate(slots, given, args.outputs, train_args)
        return {s: {None: runs_lib.load(s, p, scene_hash)} for s, p in paths.items()}
    root = Path(args.artifacts) if args.artifacts else artifacts.ROOT
    out = {s: {None: runs_lib.load(s, p, scene_hash)} for s, p in given.items()}
    for slot in (s for s in slots if s not in given):
        have = artifacts.shipped_seeds(slot, root)
        seeds = have if not args.seeds else [k for k in args.seeds if k in have]
        if not seeds:
            ships = ", ".join(f"{s} seeds {artifacts.shipped_seeds(s, root)}" for s in artifacts.shipped_slots(root))
            raise artifacts.ArtifactError(
                f"no shipped agent {slot}" + (f" with seeds {args.seeds}" if args.seeds else "") + f" in {root} "
                f"(shipped: {ships or 'none'}); train it with {artifacts.REBUILD} --agents {slot}, or pass "
                f"--runs {slot}=PATH / --outputs DIR")
        out[slot] = {k: runs_lib.load(slot, artifacts.agent(slot, k, root, scene_hash=scene_hash)) for k in seeds}
    return out


def trained_scenes(trained: dict[str, dict]) -> str:
    """The scenes the loaded agents were trained on, as ``sim.load`` options (``mesh=authors, attachment=authors``;
    ``the default scene``), for the titles of a ``--transfer`` evaluation."""
    from mjx_dlo.sim.scene import variant_args

    scenes = {", ".join(variant_args(c.get("mesh", "paper"), c.get("attachment", "top"))) or "the default scene"
              for c in (t.config for by_seed in trained.values() for t in by_seed.values())}
    return " / ".join(sorted(scenes))


def check_transfer(trained: dict[str, dict], scene_hash: str) -> None:
    """``--transfer`` with every agent trained on the evaluated scene has nothing to transfer (ValueError)."""
    hashes = {t.policy.meta.get("sim", {}).get("scene_hash") for by_seed in trained.values() for t in by_seed.values()}
    if hashes == {scene_hash}:
        raise ValueError("--transfer: every agent was trained on the scene evaluated; pass another --mesh / "
                         "--attachment, or drop --transfer")


def goal_folder(args) -> Path | None:
    """The goal-set folder of a run: ``--goal-folder``, else the ``--artifacts`` folder's ``goals/`` where it has
    one (made on its scene, as its agents were; not with ``--transfer``, whose agents' scene is another), else
    None (the package's sets, then the cache)."""
    if getattr(args, "goal_folder", None):
        return Path(args.goal_folder)
    if getattr(args, "transfer", False):
        return None
    folder = Path(args.artifacts) / "goals" if getattr(args, "artifacts", None) else None
    return folder if folder is not None and folder.is_dir() else None


def check_goal_folder(folder: str | Path | None, scene_hash: str) -> None:
    """The goal sets of an artifact folder (``<root>/goals`` beside a ``manifest.json``: ``--artifacts``' or a
    ``--goal-folder`` such as ``artifacts/3x33/goals``) must match its checksums and be of the scene evaluated
    (:func:`mjx_dlo.artifacts.verify`, ArtifactError); a plain cache folder is not checked."""
    from mjx_dlo import artifacts

    if folder is None:
        return
    folder = Path(folder)
    if (folder.parent / artifacts.MANIFEST).is_file():
        artifacts.verify(folder.parent, scene_hash=scene_hash, paths=[folder.name])


def seed_sets(trained: dict[str, dict], slots) -> list[dict]:
    """One {slot: Trained} per seed that every slot of ``slots`` has (a run given by path joins every seed)."""
    seeded = [set(trained[s]) for s in slots if None not in trained[s]]
    seeds = sorted(set.intersection(*seeded)) if seeded else [None]
    return [{s: trained[s][None if None in trained[s] else k] for s in slots} for k in seeds]


def main(argv: list[str] | None = None) -> int:
    """Run the evaluation CLI; returns the exit status (0 ok, 2 bad input / missing or corrupt run)."""
    from mjx_dlo.ddpg import CheckpointError

    argv = list(sys.argv[1:] if argv is None else argv)
    ap = build_parser()
    args = ap.parse_args(argv)
    check_args(ap, args)
    try:
        from mjx_dlo import artifacts, sim
        from mjx_dlo.evaluate import robustness

        if args.robustness:
            robustness.select(args.variants)
        slots = needed_slots(args)
        given = runs_lib.parse_runs(args.runs)
        model = sim.load(mesh=args.mesh, attachment=args.attachment)
        trained = load_trained(args, slots, given, model.scene_hash)
        if args.transfer:
            check_transfer(trained, model.scene_hash)
        check_goal_folder(goal_folder(args), model.scene_hash)
    except (runs_lib.MissingRun, CheckpointError, artifacts.ArtifactError, FileNotFoundError, ValueError,
            RuntimeError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    for by_seed in trained.values():
        for k, t in by_seed.items():
            print(("" if k is None else f"[seed {k}] ") + t.describe())
    run = Run(args, argv, model)
    run.trained = trained
    if args.compare:
        run.compare()
    if args.rewards:
        run.rewards()
    if args.orientation:
        run.orientation()
    if args.robustness:
        run.robustness()
    run.claims()
    if not args.no_pictures:
        run.write_pictures()
    if args.report:
        print(f"report: {run.write_report(args.report)}")
    print(f"results in {run.out}")
    return 0
