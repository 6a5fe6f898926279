"""The evaluation (mjx_dlo.evaluate, eval.py): metrics against hand-computed values, run discovery, and the CLI
end to end on tiny quickly-trained agents (JAX and MuJoCo backends)."""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import mjx_dlo
from mjx_dlo import sim
from mjx_dlo.ddpg import checkpoint as ckpt
from mjx_dlo.ddpg import train as T
from mjx_dlo.envs import goals, workspace
from mjx_dlo.evaluate import agents as agents_lib
from mjx_dlo.evaluate import cli, metrics, paper, robustness, runs
from mjx_dlo.evaluate.episodes import Episodes, subsample

ROOT = Path(__file__).resolve().parents[1]


# JAX's compile cache for every test here (tests/conftest.py).
pytestmark = pytest.mark.usefixtures("compile_cache")


# --------------------------------------------------------------------------- metrics


def test_metrics_equal_hand_computed_values():
    nan = np.nan
    # max error (m) after each step of 4 episodes of T = 3 steps; column 0 is the reset (never checked)
    err = np.array([
        [0.01, 0.08, 0.04, 0.02],   # below 5 cm after step 2, below 3 cm after step 3
        [0.09, 0.07, 0.06, 0.055],  # never below 5 cm: final error at step 3
        [0.20, 0.025, nan, nan],    # below 3 cm after step 1; stopped there (not recorded afterwards)
        [0.06, 0.05, 0.049, 0.01],  # 0.05 is not below 5 cm: stops at step 2 for 5 cm, at step 3 for 3 cm
    ])
    final5, ok5, k5 = metrics.final_errors(err, err, 0.05)
    np.testing.assert_array_equal(k5, [2, 3, 1, 2])
    np.testing.assert_allclose(final5, [0.04, 0.055, 0.025, 0.049])
    np.testing.assert_array_equal(ok5, [True, False, True, True])
    final3, ok3, k3 = metrics.final_errors(err, err, 0.03)
    np.testing.assert_array_equal(k3, [3, 3, 1, 3])
    np.testing.assert_allclose(final3, [0.02, 0.055, 0.025, 0.01])
    s = metrics.summarize(final5, ok5)  # cm
    assert s["sr"] == pytest.approx(0.75) and s["n"] == 4
    assert s["ae"] == pytest.approx((4.0 + 5.5 + 2.5 + 4.9) / 4)
    mean = (4.0 + 5.5 + 2.5 + 4.9) / 4
    assert s["sigma"] == pytest.approx(math.sqrt(sum((x - mean) ** 2 for x in (4.0, 5.5, 2.5, 4.9)) / 4))
    assert s["me"] == pytest.approx(2.5)
    assert metrics.sr([True, False, False, False]) == 0.25
    # success judged on another metric (the agent's reward) while the max error is reported
    crit = np.array([[1.0, 0.04, 0.01], [1.0, 0.2, 0.2]])
    rep = np.array([[1.0, 0.06, 0.02], [1.0, 0.3, 0.1]])
    final, ok, k = metrics.final_errors(crit, rep, 0.05)
    np.testing.assert_array_equal(k, [1, 2])
    np.testing.assert_allclose(final, [0.06, 0.1])
    np.testing.assert_array_equal(ok, [True, False])
    ep = Episodes(np.arange(2), crit.astype(np.float32), rep.astype(np.float32), np.zeros((2, 3, 3)), np.zeros(2),
                  np.zeros(2))
    assert ep.summary(0.05, "reward")["ae"] == pytest.approx((6 + 10) / 2)  # stops at step 1 on the reward metric
    assert ep.summary(0.05, "max")["ae"] == pytest.approx((2 + 10) / 2)  # at step 2 on the max error
    with pytest.raises(ValueError, match="criterion"):
        ep.criterion("l2")
    np.testing.assert_array_equal(subsample(1000, 4), [0, 333, 666, 999])


def test_paper_numbers_and_bar_variants():
    assert paper.table_ii("multiac6", 5, "large") == (0.96, 3.99, 3.86, 0.99)
    assert paper.table_ii("multiac6*", 3, "seen") == paper.table_i("max", 3, "seen", 100) == (0.99, 2.01, 0.64, 0.67)
    assert paper.table_i("dtw", 5, "unseen", 80) == paper.table_i("sum", 5, "unseen", 80)
    assert paper.table_ii("ac3", 5, "nowhere") is None
    variants = robustness.select()
    assert [v.key for v in variants] == ["M1-0.8", "M1-1", "M1-1.2", "M2-0.8", "M3-1", "M4-1", "M5-1.2"]
    m5 = robustness.select(["M5"])[0]
    assert m5.width ** 2 == pytest.approx(math.pi * 0.0325 ** 2)  # the cylinder's area
    assert m5.mass / m5.length == pytest.approx(0.2 / 1.03 * (m5.width / 0.05) ** 2)  # the training bar's density
    assert sum(v.paper_successes for v in variants) / sum(v.paper_n for v in variants) == pytest.approx(
        paper.ROBUSTNESS_OVERALL, abs=0.01)
    with pytest.raises(ValueError, match="unknown bar variant"):
        robustness.select(["M9"])


# --------------------------------------------------------------------------- runs


def _fake_run(root: Path, mode: str, name: str, reward: str = "max") -> Path:
    """A run folder with a checkpoint's meta.json only (enough for finding runs)."""
    folder = root / mode / name / "checkpoints" / "step-0000000001"
    folder.mkdir(parents=True)
    meta = {"format": ckpt.FORMAT, "version": ckpt.EXPORT_VERSION, "env": {"mode": mode}, "config": {"reward": reward}}
    (folder / ckpt.META).write_text(json.dumps(meta))
    return root / mode / name


def test_runs_are_found_by_saved_config(tmp_path):
    old = _fake_run(tmp_path, "position", "a", "max")
    mean = _fake_run(tmp_path, "position", "b", "mean")
    new = _fake_run(tmp_path, "position", "c", "max")
    t = (new / "checkpoints" / "step-0000000001" / ckpt.META).stat().st_mtime
    import os

    os.utime(old / "checkpoints" / "step-0000000001" / ckpt.META, (t - 100, t - 100))
    assert runs.find_run(tmp_path, "position") == new
    assert runs.find_run(tmp_path, "position:mean") == mean
    assert runs.find_run(tmp_path, "position:dtw") is None
    with pytest.raises(runs.MissingRun) as e:
        runs.locate(["position:max", "position:dtw", "orientation"], {}, tmp_path)
    msg = str(e.value)
    assert "python train.py agent=position reward=dtw" in msg
    assert "python train.py agent=orientation\n" in msg + "\n"
    assert e.value.slots == ["position:dtw", "orientation"]
    assert runs.locate(["position"], {"position:max": old}, tmp_path) == {"position:max": old}
    with pytest.raises(ValueError, match="unknown run slot"):
        runs.parse_runs(["walker=x"])
    with pytest.raises(FileNotFoundError):
        runs.parse_runs([f"position={tmp_path / 'nope'}"])


# --------------------------------------------------------------------------- the CLI end to end


def _tiny_goal_sets(model, folder: Path, rng) -> None:
    """Test sets of 8 goals each on ``model``'s scene (random shapes near its bar at rest, one per orientation),
    saved where the cache would keep generated ones (``n_per_zeta=1``, seed 0)."""
    rest = np.asarray(sim.features(model, sim.init(model)))
    for name in ("seen", "unseen", "large"):
        pts = rest[None] + rng.normal(0.0, 0.03, (8, 4, 3))
        goals.save(goals.set_path(name, model, 0, 1, "paths", folder), goals.goal_set(pts, workspace.ZETAS), model,
                   {"test": True})


@pytest.fixture(scope="module")
def tiny(tmp_path_factory, model):
    """Tiny goal sets (8 goals each: random shapes near the bar at rest, one per orientation) in a temporary
    cache, and tiny agents trained for a few steps: Agent_p (position) and the paper's stepped Agent_o."""
    root = tmp_path_factory.mktemp("eval")
    cache = root / "cache"
    _tiny_goal_sets(model, cache / "goals", np.random.default_rng(0))
    seen = goals.load(goals.set_path("seen", model, 0, 1, "paths", cache / "goals"), model)
    for mode, one_shot in (("orientation", False), ("orientation", True), ("position", False)):
        env = mjx_dlo.make(mode, goals=seen, model=model, episode_length=2, one_shot=one_shot)
        cfg = T.TrainConfig(mode=mode, num_envs=2, episodes=2, batch_size=4, hidden=(16, 16), log_every=2,
                            checkpoint_every=0, n_per_zeta=1, one_shot=one_shot)
        T.train(cfg, env, out=root / "outputs" / mode / f"20260101-000000-s0{'-1shot' * one_shot}",
                log=lambda *_: None)
    return root


class _Programs:
    """What the program cache needs of an environment: its ``programs`` and the real :meth:`Env.compiled`."""

    compiled = mjx_dlo.envs.Env.compiled

    def __init__(self):
        self.programs = {}


def _mappings() -> int:
    with open("/proc/self/maps") as f:
        return sum(1 for _ in f)


@pytest.mark.skipif(not Path("/proc/self/maps").exists(), reason="needs Linux's /proc/self/maps")
def test_rollout_programs_are_shared_across_seeds_and_released():
    """Every seed of one architecture shares one rollout program per environment, and :func:`episodes.release`
    frees the executables: a run of every table would otherwise pass Linux's vm.max_map_count."""
    import jax
    import jax.numpy as jnp

    from mjx_dlo.ddpg.networks import make_networks
    from mjx_dlo.evaluate import episodes

    env = _Programs()
    seed0, seed1, wider = (make_networks(30, 3, h) for h in ((16, 16), (16, 16), (32, 32)))
    run = episodes.rollout_program(env, seed0.act, 2)
    assert episodes.rollout_program(env, seed1.act, 2) is run
    assert episodes.rollout_program(env, wider.act, 2) is not run
    assert episodes.rollout_program(env, seed0.act, 3) is not run

    def many_kernels(x):
        for i in range(60):
            x = jnp.sort(jnp.cos(x) * (i + 1.0)) + jnp.cumsum(x)
        return x

    before = _mappings()
    env.compiled(("big",), lambda: jax.jit(many_kernels))(jnp.ones(1000)).block_until_ready()
    compiled = _mappings()
    assert compiled > before + 50
    episodes.release([env])
    assert env.programs == {}
    assert _mappings() < compiled - (compiled - before) // 2


def read_csv(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.mark.filterwarnings("ignore:os.fork")  # imageio-ffmpeg's encoder subprocess for the episode video
def _programs_at_each_agent(monkeypatch) -> list[tuple[str, int]]:
    """Record, as each agent starts, how many compiled programs the suite's environments hold (a list filled in
    as ``eval.py --compare`` runs)."""
    seen, real = [], agents_lib.run_agent

    def run(agent, trained, suite, **kwargs):
        seen.append((agent, sum(len(e.programs) for e in suite._envs.values())))
        return real(agent, trained, suite, **kwargs)

    monkeypatch.setattr(agents_lib, "run_agent", run)
    return seen


def test_compare_end_to_end(tiny, monkeypatch, capsys):
    monkeypatch.setenv("MJX_DLO_CACHE", str(tiny / "cache"))
    programs = _programs_at_each_agent(monkeypatch)
    out, report = tiny / "eval", tiny / "docs" / "RESULTS.md"
    argv = ["--compare", "multiac6", "multiac6*", "--orientation", "--backend", "jax", "mujoco", "--outputs",
            str(tiny / "outputs"), "--goals-per-set", "2", "--n-per-zeta", "1", "--steps", "2", "--out",
            str(out), "--report", str(report), "--no-progress"]
    assert cli.main(argv) == 0
    printed = capsys.readouterr().out
    assert "Table II" in printed and "Table III" in printed
    # MultiAC6* runs MultiAC6's Agent_p: its programs are kept for it, not compiled again
    assert next(n for a, n in programs if a == "multiac6*") > 0, programs
    for name in ("compare", "orientation", "orientation-stepped"):
        for ext in ("csv", "md", "png"):
            assert (out / f"{name}.{ext}").stat().st_size > 0, (name, ext)
    rows = read_csv(out / "compare.csv")
    ours = {(r["agent"], r["backend"], r["set"], r["delta_cm"]): r for r in rows if r["source"] == "ours"}
    assert len(ours) == 2 * 2 * 3 * 2 and all(int(r["n"]) == 2 for r in ours.values())
    for (agent, backend, s, d), r in ours.items():
        sr, ae, me = float(r["sr"]), float(r["ae"]), float(r["me"])
        assert 0.0 <= sr <= 1.0 and 0.0 < me <= ae
        if backend == "mujoco":  # the C engine stepping the same episodes agrees with the JAX engine
            j = ours[(agent, "jax", s, d)]
            assert abs(ae - float(j["ae"])) < 0.2 and float(r["sr"]) == float(j["sr"]), (r, j)
    paper_rows = [r for r in rows if r["source"] == "paper"]
    assert {(r["agent"], r["set"], r["delta_cm"]) for r in paper_rows} == {
        (a, s, d) for a in ("multiac6", "multiac6*") for s in ("seen", "unseen", "large") for d in ("5.0", "3.0")}
    seen5 = next(r for r in paper_rows if (r["agent"], r["set"], r["delta_cm"]) == ("multiac6", "seen", "5.0"))
    assert float(seen5["ae"]) == 3.02
    o = read_csv(out / "orientation.csv")
    assert {r["set"] for r in o} == {"seen", "unseen", "large"}
    for r in o:
        assert float(r["sr_1step_1deg"]) <= float(r["sr_1step_3deg"]) <= float(r["sr_3step_3deg"]) + (
            r["source"] == "paper")
    text = report.read_text()
    for name in ("compare-jax-mujoco", "orientation"):  # both engines: a section apart from the JAX-only table
        assert f"<!-- eval:{name} -->" in text and f"<!-- /eval:{name} -->" in text
    assert "Command: `python eval.py --compare multiac6 'multiac6*'" in text and "| MultiAC6 (paper) | 5 |" in text
    assert (report.parent / "figures" / "eval" / "compare-jax-mujoco-compare.png").is_file()
    try:
        import mjx_dlo.viz  # noqa: F401
    except ImportError:
        pass
    else:
        assert (out / "episode_strip.png").is_file() and (out / "episode_bar3d.png").is_file()
        assert "figures/eval/compare-jax-mujoco-episode_strip.png" in text
    # a second run with another table keeps the first run's sections in the report
    assert cli.main(["--orientation", "--outputs", str(tiny / "outputs"), "--goals-per-set", "1",
                     "--n-per-zeta", "1", "--out", str(tiny / "eval2"), "--report", str(report),
                     "--no-progress"]) == 0
    assert "<!-- eval:compare-jax-mujoco -->" in report.read_text()
    assert report.read_text().count("<!-- eval:orientation -->") == 1


def test_jacobian_servo_beside_ddpg(tiny, monkeypatch):
    """``--compare jacobian multiac6*``: the servo's Table II rows (one deterministic run, no trained policy) and
    the table of what learning adds, whose shares of goals solved by one agent only are consistent with the two
    success rates (SR_ddpg - SR_servo = only DDPG - only servo, on the same goals)."""
    monkeypatch.setenv("MJX_DLO_CACHE", str(tiny / "cache"))
    programs = _programs_at_each_agent(monkeypatch)
    out = tiny / "eval-jacobian"
    argv = ["--compare", "jacobian", "multiac6*", "--outputs", str(tiny / "outputs"), "--goals-per-set", "3",
            "--n-per-zeta", "1", "--steps", "3", "--out", str(out), "--no-progress", "--no-pictures"]
    assert cli.main(argv) == 0
    # no later agent runs the servo: its programs (on the same environment) are freed before MultiAC6* starts
    assert programs == [("jacobian", 0), ("multiac6*", 0)], programs
    rows = [r for r in read_csv(out / "compare.csv") if r["agent"] == "jacobian"]
    assert {(r["set"], r["delta_cm"]) for r in rows} == {(s, d) for s in ("seen", "unseen", "large")
                                                          for d in ("5.0", "3.0")}
    assert all(r["source"] == "ours" and r["seeds"] == "1" and r["n"] == "3" for r in rows)
    base = read_csv(out / "baseline.csv")
    assert len(base) == 3 * 2 and {r["agent"] for r in base} == {"multiac6*"}
    servo = {(r["set"], r["delta_cm"]): float(r["sr"]) for r in rows}
    for r in base:
        assert float(r["sr_jacobian"]) == servo[(r["set"], r["delta_cm"])]
        assert math.isclose(float(r["sr"]) - float(r["sr_jacobian"]), float(r["only_ddpg"]) - float(r["only_jacobian"]),
                            abs_tol=1e-9)
        assert r["verdict"] in ("DDPG wins", "servo wins", "inconclusive")


def test_bad_input_gives_clear_errors(tiny, tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["--compare", "ac9"])
    assert e.value.code == 2 and "unknown agent 'ac9'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli.main([])
    assert "nothing to evaluate" in capsys.readouterr().err
    # a corrupt checkpoint
    run = tmp_path / "broken"
    src = ckpt.resolve(tiny / "outputs" / "position" / "20260101-000000-s0")
    dst = ckpt.export_policy(src, run / "checkpoints" / "step-1")  # the layout of the format before orbax
    (dst / ckpt.POLICY).write_bytes(b"not msgpack")
    assert cli.main(["--compare", "multiac6*", "--runs", f"position={run}"]) == 2
    err = capsys.readouterr().err
    assert "corrupt" in err and "policy.msgpack" in err
    # a run trained with another reward in a reward's slot
    assert cli.main(["--rewards", "mean", "--runs", f"position:mean={src.parents[1]}"]) == 2
    assert "trained with reward 'max'" in capsys.readouterr().err


def test_transfer_evaluates_agents_of_another_scene(tiny, monkeypatch, capsys):
    """Agents trained on the default bar are refused on another mesh unless ``--transfer`` is passed; with it they
    run on that mesh's goal sets (made on its scene, not the training scene's), and every table and report section
    says both scenes. ``--transfer`` on the training scene itself has nothing to transfer."""
    monkeypatch.setenv("MJX_DLO_CACHE", str(tiny / "cache"))
    other = sim.load(mesh="3x5")
    _tiny_goal_sets(other, tiny / "cache" / "goals", np.random.default_rng(1))
    argv = ["--compare", "multiac6*", "--outputs", str(tiny / "outputs"), "--goals-per-set", "1", "--n-per-zeta",
            "1", "--steps", "2", "--no-progress", "--no-pictures"]
    assert cli.main([*argv, "--mesh", "3x5"]) == 2
    assert "trained on another scene" in capsys.readouterr().err
    assert cli.main([*argv, "--transfer"]) == 2
    assert "every agent was trained on the scene evaluated" in capsys.readouterr().err
    out, report = tiny / "eval-transfer", tiny / "docs" / "TRANSFER.md"
    assert cli.main([*argv, "--mesh", "3x5", "--transfer", "--out", str(out), "--report", str(report)]) == 0
    table = (out / "compare.md").read_text()
    assert "(mesh=3x5; agents trained on the default scene)" in table and "without retraining" in table
    rows = [r for r in read_csv(out / "compare.csv") if r["source"] == "ours"]
    assert {r["set"] for r in rows} == {"seen", "unseen", "large"} and all(r["n"] == "1" for r in rows)
    assert "<!-- eval:compare-mesh=3x5-transfer -->" in report.read_text()


def test_missing_checkpoint_names_the_training_command(tmp_path):
    """``python eval.py`` itself (a subprocess): no run -> exit 2 and the exact train.py commands."""
    r = subprocess.run([sys.executable, "eval.py", "--compare", "ac6", "multiac6", "--outputs", str(tmp_path)],
                       cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    for cmd in ("python train.py agent=ac6", "python train.py agent=position\n",
                "python train.py agent=orientation\n", "--train-missing"):
        assert cmd in r.stderr, r.stderr
    # multiac6-oracle, the spelling a shell leaves alone, is MultiAC6*: Agent_p alone
    r = subprocess.run([sys.executable, "eval.py", "--compare", "multiac6-oracle", "--outputs", str(tmp_path)],
                       cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "python train.py agent=position\n" in r.stderr, r.stderr
    assert "agent=orientation" not in r.stderr, r.stderr


def test_report_sections_per_engine():
    """A comparison on MuJoCo's C engine, on the authors' zeta = 0 AC sets, or any table on another scene gets its
    own report section: it does not replace the JAX table on the paper's sets and scene."""
    from types import SimpleNamespace

    def run(*backends, ac_sets="paper", mesh="paper", attachment="top"):
        return SimpleNamespace(args=SimpleNamespace(backend=list(backends), ac_sets=ac_sets, mesh=mesh,
                                                    attachment=attachment))

    assert cli.Run.section_name(run("jax"), "compare") == "compare"
    assert cli.Run.section_name(run("jax", "mujoco"), "compare") == "compare-jax-mujoco"
    assert cli.Run.section_name(run("mujoco"), "orientation") == "orientation"
    assert cli.Run.section_name(run("jax", ac_sets="flat"), "compare") == "compare-flat"  # the authors' AC sets
    authors = run("jax", mesh="authors", attachment="authors")
    assert cli.Run.section_name(authors, "compare") == "compare-mesh=authors-attachment=authors"
    assert cli.Run.section_name(authors, "claims") == "claims-mesh=authors-attachment=authors"
    assert cli.Run.section_name(run("jax", mesh="fine"), "rewards") == "rewards-mesh=fine"
    moved = run("jax", mesh="3x33")
    moved.args.transfer = True  # the default bar's agents on another mesh: not the section of agents trained there
    assert cli.Run.section_name(moved, "compare") == "compare-mesh=3x33-transfer"
    # the claims judge the paper's protocol: a flat run leaves their section alone (it would call _emit)
    flat = run("jax", ac_sets="flat")
    flat.tables, flat.section_name = [SimpleNamespace(name="compare")], lambda t: cli.Run.section_name(flat, t)
    cli.Run.claims(flat)
