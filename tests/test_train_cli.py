"""``python train.py``: the Hydra CLI end to end, in subprocesses (fresh goal cache, persistent compile cache)."""

from __future__ import annotations

import csv
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mjx_dlo import ddpg

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def cli_env(tmp_path_factory, compile_cache):
    """Environment of the CLI runs: a temporary MJX_DLO_CACHE (goal sets generated afresh, shared by the tests
    of this module) and JAX's persistent compilation cache in .pytest_cache (tests/conftest.py)."""
    return {**os.environ, "MJX_DLO_CACHE": str(tmp_path_factory.mktemp("cache")), "PYTHONPATH": str(ROOT),
            "JAX_COMPILATION_CACHE_DIR": compile_cache}


def run_cli(args: list[str], env: dict, timeout: int = 400) -> subprocess.CompletedProcess:
    r = subprocess.run([sys.executable, "train.py", *args], cwd=ROOT, env=env, capture_output=True, text=True,
                       timeout=timeout)
    assert r.returncode == 0, f"train.py {' '.join(args)} failed:\n{r.stdout[-2000:]}\n{r.stderr[-4000:]}"
    return r


def read_csv(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_orientation_agent_trains(tmp_path, cli_env):
    out = tmp_path / "orientation"
    r = run_cli(["agent=orientation", "n_per_zeta=1", f"out={out}", "progress=false"], cli_env)
    rows = read_csv(out / "metrics.csv")
    assert int(rows[-1]["step"]) == 60 * 100 and float(rows[-1]["transitions"]) == 60 * 100 * 32  # the paper's
    m = re.search(r"evaluation on (\d+) goals: success ([\d.]+)", r.stdout)
    assert m and int(m.group(1)) == 8, r.stdout
    assert float(m.group(2)) >= 0.75, r.stdout  # Agent_o is given zeta: it learns to turn the gripper to it
    assert (out / "tb").is_dir() and (out / "config.yaml").is_file()
    act = ddpg.load_policy(out, mode="orientation", obs_size=18)
    a = np.asarray(act(np.zeros((5, 18), np.float32)))
    assert a.shape == (5, 3) and np.all(np.abs(a) <= 1)


def test_position_agent_tiny_run(tmp_path, cli_env):
    out = tmp_path / "position"
    args = ["agent=position", "num_envs=2", "episodes=1", "episode_length=3", "n_per_zeta=1", "batch_size=4",
            f"out={out}", "progress=false"]
    r = run_cli(args, cli_env)
    rows = read_csv(out / "metrics.csv")
    assert [int(x["step"]) for x in rows] == [3] and float(rows[0]["updates"]) == 2, rows
    assert "checkpoints/3" in r.stdout
    act = ddpg.load_policy(out)
    assert act.mode == "position" and np.asarray(act(np.zeros(30, np.float32))).shape == (3,)
    # a second run into the same folder without resume is refused with a clear message
    r = subprocess.run([sys.executable, "train.py", *args], cwd=ROOT, env=cli_env, capture_output=True, text=True,
                       timeout=400)
    assert r.returncode == 2 and "pass resume=true" in r.stderr, r.stderr[-2000:]


def test_a_run_on_the_authors_scene_is_evaluated_on_it_only(tmp_path, cli_env):
    """``mesh=authors attachment=authors``: the run trains on that scene (its hash in the checkpoint), and
    ``eval.py`` refuses it on the default scene, naming the options that select its own."""
    from mjx_dlo import sim

    out = tmp_path / "authors"
    run_cli(["agent=position", "mesh=authors", "attachment=authors", "num_envs=2", "episodes=1", "episode_length=3",
             "n_per_zeta=1", "batch_size=4", f"out={out}", "progress=false"], cli_env)
    meta = ddpg.load_policy(out).meta
    assert meta["sim"]["scene_hash"] == sim.load(mesh="authors", attachment="authors").scene_hash
    assert meta["config"]["mesh"] == "authors" and meta["config"]["attachment"] == "authors"
    r = subprocess.run([sys.executable, "eval.py", "--rewards", "max", "--runs", f"position:max={out}",
                        "--no-progress"], cwd=ROOT, env=cli_env, capture_output=True, text=True, timeout=400)
    assert r.returncode == 2 and "trained on another scene" in r.stderr and "--attachment" in r.stderr, r.stderr
    bad = subprocess.run([sys.executable, "train.py", "agent=position", "attachment=fingers"], cwd=ROOT,
                         env=cli_env, capture_output=True, text=True, timeout=400)
    assert bad.returncode != 0 and "attachment must be one of" in bad.stdout + bad.stderr


def test_budget_groups_compose():
    """``budget=fast`` sets the CPU recipe over the agent's defaults with the paper's transition budget (32 x 100
    x 300 = 240 x 40 x 100 = 960,000 transitions); command-line keys still win."""
    from hydra import compose, initialize_config_dir

    from mjx_dlo import train as train_cli  # registers the structured schema

    with initialize_config_dir(config_dir=str(train_cli.CONF), version_base=None):
        paper = compose("config", overrides=["agent=position"])
        fast = compose("config", overrides=["agent=position", "budget=fast"])
        mine = compose("config", overrides=["agent=ac6", "budget=fast", "num_envs=64", "minutes=5"])
    transitions = lambda c: c.num_envs * c.episodes * c.episode_length  # noqa: E731
    assert (paper.episode_length, paper.episodes, paper.updates_per_step, paper.minutes) == (300, 100, 1, None)
    assert (fast.num_envs, fast.episode_length, fast.updates_per_step, fast.minutes) == (240, 100, 32, None)
    assert transitions(paper) == transitions(fast) == 960_000
    assert (mine.mode, mine.num_envs, mine.minutes, mine.updates_per_step) == ("ac6", 64, 5, 32)
