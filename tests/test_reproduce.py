"""The paper's tables from a clean checkout: eval.py on the shipped agents and goal sets (no training, no goal
generation), and the reproduce pipeline end to end at a tiny budget, stopped and resumed."""

from __future__ import annotations

import csv
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from mjx_dlo import artifacts, reproduce
from mjx_dlo.ddpg import checkpoint as ckpt
from mjx_dlo.evaluate import agents as agents_lib

ROOT = Path(__file__).resolve().parents[1]


def read_csv(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def outputs_listing() -> dict[str, int]:
    """The files under the checkout's ``outputs/`` (eval.py's default ``--out``) and their modification times, ns."""
    return {str(f): f.stat().st_mtime_ns for f in (ROOT / "outputs").rglob("*") if f.is_file()}


def test_eval_runs_from_the_shipped_artifacts(tmp_path):
    """``python eval.py --compare ac3 ac6 multiac6 --goals-per-set 16`` on a fresh cache: every shipped seed of
    the agents of Table II that ship (MultiAC6 at least), and nothing is trained or generated."""
    agents = [a for a in ("ac3", "ac6", "multiac6") if all(artifacts.shipped_seeds(s) for s in agents_lib.NEEDS[a])]
    assert "multiac6" in agents
    cache = tmp_path / "cache"
    env = {**os.environ, "MJX_DLO_CACHE": str(cache)}
    before = outputs_listing()
    r = subprocess.run([sys.executable, "eval.py", "--compare", *agents, "--goals-per-set", "16", "--out",
                        str(tmp_path / "eval"), "--no-pictures", "--no-progress"], cwd=ROOT, env=env,
                       capture_output=True, text=True, timeout=1200)
    assert r.returncode == 0, r.stderr[-3000:]
    assert not (cache / "goals").exists()  # the shipped goal sets were used
    assert outputs_listing() == before  # the tables went to --out, nothing into the checkout's outputs/
    rows = [x for x in read_csv(tmp_path / "eval" / "compare.csv") if x["source"] == "ours"]
    for a in agents:
        mine = [x for x in rows if x["agent"] == a]
        seeds = len(set.intersection(*(set(artifacts.shipped_seeds(s)) for s in agents_lib.NEEDS[a])))
        assert len(mine) == 3 * 2 and all(int(x["n"]) == 16 and int(x["seeds"]) == seeds for x in mine), mine
        for x in mine:
            if seeds > 1:
                assert float(x["sr_lo"]) <= float(x["sr"]) <= float(x["sr_hi"])


def test_reproduce_tiny_budget_stops_and_resumes(tmp_path, monkeypatch, capsys, compile_cache):
    """The whole pipeline at a tiny budget (8-goal sets, a few training steps): the first call stops after one
    training job (--max-jobs 1, as an interrupted run would), the second goes on without redoing it, exports
    verified artifacts with validation curves and makes the tables from them."""
    monkeypatch.setenv("MJX_DLO_CACHE", str(tmp_path / "cache"))
    root, out = tmp_path / "root", tmp_path / "out"
    argv = ["--agents", "orientation", "orientation:one_shot", "position:max", "--seeds", "0", "--root", str(root),
            "--out", str(out),
            "--n-per-zeta", "1", "--train-args", "num_envs=4 episodes=2 episode_length=3 updates_per_step=1 "
            "batch_size=8 checkpoint_every=1 log_every=3 hidden=[32,32]", "--eval-args=--no-pictures --steps 3",
            "--no-progress"]
    assert reproduce.main([*argv, "--dry-run"]) == 0
    assert reproduce.main([*argv, "--max-jobs", "1"]) == 3
    first = ckpt.checkpoints(out / "orientation" / "s0" / "checkpoints")
    assert len(first) == 2 and not (out / "position-max" / "s0" / "checkpoints").exists()
    stamp = ckpt.saved_at(first[-1])
    assert reproduce.main(argv) == 0
    assert ckpt.saved_at(first[-1]) == stamp  # not trained again
    man = artifacts.verify(root)
    assert any(k.startswith("agents/position-max/s0/") for k in man["files"])
    curve = read_csv(artifacts.agent_path("position:max", 0, root) / "curve.csv")
    assert [int(c["transitions"]) for c in curve] == [12, 24] and all(0 <= float(c["success"]) <= 1 for c in curve)
    vals = [p.name for p in (root / "goals").glob("val-*")]
    assert len(vals) == 1 and "-n1-" in vals[0]  # one validation set, made with the test sets: the curves' own
    assert all(int(c["n"]) == 8 for c in curve)
    compare = read_csv(out / "eval" / "compare.csv")
    assert {x["agent"] for x in compare} == {"multiac6", "multiac6-oneshot", "multiac6*"}
    assert (out / "eval" / "orientation.csv").is_file() and (out / "learning_curves.png").is_file()
    # --score: a run folder's validation curve and recipe, for choosing recipes on val
    capsys.readouterr()
    run = out / "position-max" / "s0"
    assert reproduce.main(["--score", str(run), "--root", str(root), "--n-per-zeta", "1"]) == 0
    row = next(line for line in capsys.readouterr().out.splitlines() if line.startswith(f"| {run} |"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[1:6] == ["4", "3", "2", "1", "8"] and cells[6] == "24"
    assert float(cells[7]) == round(float(curve[-1]["success"]), 3)
    shipped = artifacts.agent_path("position:max", 0, root)  # an exported agent: its curve, no checkpoints
    assert reproduce.main(["--score", str(shipped), "--root", str(root), "--n-per-zeta", "1"]) == 0
    assert f"| {shipped} | 4 | 3 | 2 | 1 | 8 | 24 |" in capsys.readouterr().out
    assert reproduce.main(["--score", str(tmp_path), "--root", str(root)]) == 2
    assert "not a training run folder" in capsys.readouterr().err
    # a fresh clone of a repository holding the artifact folder, without the run folders: what is exported is
    # kept, on the same config only
    shutil.rmtree(out)
    assert reproduce.main([*argv, "--dry-run"]) == 0
    assert "3 of 3 trainings already done" in capsys.readouterr().out
    assert reproduce.main([*argv, "--max-jobs", "0"]) == 0  # nothing to train: straight to the tables
    assert not (out / "position-max").exists() and (out / "eval" / "compare.csv").is_file()
    changed = [a.replace("episodes=2", "episodes=3") for a in argv]
    assert reproduce.main([*changed, "--dry-run"]) == 0
    assert "0 of 3 trainings already done" in capsys.readouterr().out


@pytest.mark.parametrize("launcher", ["joblib", "submitit_slurm"])
def test_multirun_commands_sweep_the_seeds(tmp_path, launcher):
    """With a launcher, the seeds of each agent are one Hydra multirun whose runs land in the same folders."""
    js = reproduce.jobs(["position:max", "orientation"], [0, 1, 2], tmp_path)
    cmds = reproduce.multirun_commands(js, launcher, 2)
    assert len(cmds) == 2
    pos = next(c for c in cmds if "agent=position" in c)
    assert "--multirun" in pos and f"hydra/launcher={launcher}" in pos and "seed=0,1,2" in pos
    assert f"out={tmp_path / 'position-max' / 's${seed}'}" in pos
    assert ("hydra.launcher.n_jobs=2" in pos) == (launcher == "joblib")


def test_reproduce_on_another_scene_needs_its_own_artifact_folder(tmp_path, capsys):
    """``--mesh authors --attachment authors``: every job trains on that scene; the shipped artifacts (the default
    scene's) are not overwritten, so it needs ``--root``."""
    scene = ["--mesh", "authors", "--attachment", "authors", "--agents", "ac3", "--seeds", "0"]
    assert reproduce.main([*scene, "--out", str(tmp_path / "out"), "--dry-run"]) == 2
    assert "pass --root" in capsys.readouterr().err
    assert reproduce.main([*scene, "--root", str(tmp_path / "root"), "--out", str(tmp_path / "out"),
                           "--dry-run"]) == 0
    authors = capsys.readouterr().out
    assert "mesh=authors" in authors
    # the estimate follows the mesh's measured cost; a mesh of no measured rate says so instead of guessing
    assert reproduce.main(["--agents", "ac3", "--seeds", "0", "--out", str(tmp_path / "out"), "--dry-run"]) == 0
    minutes = [int(re.search(r"about (\d+) min ->", out).group(1)) for out in (authors, capsys.readouterr().out)]
    assert minutes[0] == pytest.approx(minutes[1] * reproduce.MESH_COST[reproduce.mesh_key("authors")], abs=1)
    assert reproduce.main(["--mesh", "fine", "--agents", "ac3", "--seeds", "0", "--root", str(tmp_path / "root"),
                           "--out", str(tmp_path / "out"), "--dry-run"]) == 0
    hours = int(re.search(r"about (\d+) h ->", capsys.readouterr().out).group(1))
    assert hours == pytest.approx(minutes[1] * reproduce.MESH_COST[reproduce.mesh_key("fine")] / 60, abs=1)
    # the same bar by its size plans the same
    assert reproduce.main(["--mesh", "4x65", "--agents", "ac3", "--seeds", "0", "--root", str(tmp_path / "root"),
                           "--out", str(tmp_path / "out"), "--dry-run"]) == 0
    assert f"about {hours} h ->" in capsys.readouterr().out
    assert reproduce.main(["--mesh", "5x9", "--agents", "ac3", "orientation", "--seeds", "0", "--root",
                           str(tmp_path / "root"), "--out", str(tmp_path / "out"), "--dry-run"]) == 0
    other = capsys.readouterr().out
    assert "no measured rate on mesh 5x9" in other and "expected CPU time on a 2-core machine: unknown" in other
    assert reproduce.main(["--mesh", "coarse", "--root", str(tmp_path / "root"), "--dry-run"]) == 2
    assert "unknown mesh" in capsys.readouterr().err


def test_a_subset_of_agents_makes_only_the_tables_it_completes():
    """Table II needs AC3, AC6 and both MultiAC6 slots; Agent_o alone completes no table (Table III needs both
    kinds), so the pipeline stops after exporting it instead of calling eval.py with nothing to do."""
    table2 = reproduce._available(reproduce.EVAL_ARGS, {"ac3", "ac6", "position:max", "orientation"})
    assert table2[0] == "--compare" and {"ac3", "ac6", "multiac6"} <= set(table2) and "--orientation" not in table2
    assert reproduce._available(reproduce.EVAL_ARGS, {"orientation"}) == []


def test_plan_durations_never_read_zero():
    """The plan's durations: Agent_o's 192,000 transitions (about 29 s of training) read "under 1 min", not
    "about 0 min"; minutes up to 2 h, hours beyond."""
    seconds = reproduce.SECONDS_PER_1K["orientation"] * 192
    assert reproduce._about(seconds) == "under 1 min"
    assert reproduce._about(120) == "about 2 min" and reproduce._about(7140) == "about 119 min"
    assert reproduce._about(10800) == "about 3 h"
