"""The shipped artifacts (mjx_dlo/pretrained: agents, goal sets, manifest; artifacts/<scene>: those of other
scenes): what ships verifies, and a corrupt file, another scene or another simulator version is a clear error
that says how to rebuild."""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mjx_dlo import artifacts, sim
from mjx_dlo.envs import goals, workspace
from mjx_dlo.evaluate import cli, runs
from mjx_dlo.version import SIM_VERSION

ROOT = Path(__file__).resolve().parents[1]

#: The artifact folders of other scenes that ship in the repository: folder -> sim.load keyword arguments.
SCENES = {ROOT / "artifacts" / "authors": {"mesh": "authors", "attachment": "authors"}}
#: The goal-set folders of the transfer tables (docs/RESULTS.md: the default bar's agents on finer bars):
#: folder -> (sim.load keyword arguments, {set: goals per orientation}).
TRANSFER = {ROOT / "artifacts" / "3x33": ({"mesh": "3x33"}, {"seen": 50, "unseen": 50, "large": 50}),
            ROOT / "artifacts" / "fine": ({"mesh": "fine"}, {"seen": 8, "unseen": 8, "large": 8})}


@pytest.fixture()
def copy(tmp_path):
    """A copy of the shipped artifact folder."""
    dst = tmp_path / "pretrained"
    shutil.copytree(artifacts.ROOT, dst)
    return dst


def test_shipped_artifacts_verify(model):
    """Every shipped file matches its checksum; the manifest names this simulator version and scene; the goal
    sets of every table and the validation set ship, and so does every agent of Table II (AC3, AC6, both kinds
    of MultiAC6) and Table III; each loads and acts. Both kinds of Agent_o ship 3 seeds."""
    man = artifacts.verify(scene_hash=model.scene_hash)
    assert man["sim_version"] == SIM_VERSION and man["scene_hash"] == model.scene_hash
    for name in goals.SETS:
        n = goals.VAL_N_PER_ZETA if name == "val" else 125
        g = goals.load_or_generate(model, name, n_per_zeta=n, folder=None, progress=False)
        assert (goals.SHIPPED / goals.file_name(name, model, 0, n, "paths")).is_file()
        assert len(g) == 8 * n
    for slot in ("ac3", "ac6", "position:max", "orientation", "orientation:one_shot"):
        seeds = artifacts.shipped_seeds(slot)
        assert len(seeds) >= (3 if slot.startswith("orientation") else 1), (slot, seeds)
        policy = runs.load(slot, artifacts.agent(slot, seeds[0], scene_hash=model.scene_hash)).policy
        assert policy.meta["sim_version"] == SIM_VERSION
        assert policy(np.zeros(policy.obs_size)).shape == (policy.action_size,)


def test_corrupt_artifact_is_a_clear_error(copy, model, capsys):
    seed = artifacts.shipped_seeds("position:max", copy)[0]
    policy = artifacts.agent_path("position:max", seed, copy) / "policy.msgpack"
    data = bytearray(policy.read_bytes())
    data[len(data) // 2] ^= 0xFF
    policy.write_bytes(bytes(data))
    with pytest.raises(artifacts.ArtifactError, match="corrupt.*python -m mjx_dlo.reproduce"):
        artifacts.agent("position:max", seed, copy)
    assert cli.main(["--compare", "multiac6*", "--artifacts", str(copy), "--no-progress"]) == 2
    assert "is corrupt" in capsys.readouterr().err
    (copy / artifacts.MANIFEST).write_text("{not json")
    with pytest.raises(artifacts.ArtifactError, match="corrupt"):
        artifacts.verify(copy)
    (copy / artifacts.MANIFEST).unlink()
    with pytest.raises(artifacts.ArtifactError, match="missing"):
        artifacts.verify(copy)


def test_other_scene_or_simulator_version_is_a_clear_error(copy, model):
    man = json.loads((copy / artifacts.MANIFEST).read_text())
    (copy / artifacts.MANIFEST).write_text(json.dumps({**man, "scene_hash": "0" * 64}))
    with pytest.raises(artifacts.ArtifactError, match="another scene|made on scene"):
        artifacts.verify(copy, scene_hash=model.scene_hash)
    (copy / artifacts.MANIFEST).write_text(json.dumps({**man, "sim_version": SIM_VERSION + 1}))
    with pytest.raises(artifacts.ArtifactError, match=f"simulator version {SIM_VERSION + 1}.*rebuild"):
        artifacts.verify(copy)
    # a goal set made by another simulator version, or on another scene
    src = next((copy / "goals").glob("seen-*.npz"))
    with np.load(src, allow_pickle=False) as f:
        data = {k: f[k] for k in f.files}
    np.savez(copy / "old.npz", **{**data, "sim_version": SIM_VERSION + 1})
    with pytest.raises(ValueError, match="simulator version.*regenerate"):
        goals.load(copy / "old.npz", model)
    np.savez(copy / "other.npz", **{**data, "scene_hash": "0" * 64})
    with pytest.raises(ValueError, match="another scene"):
        goals.load(copy / "other.npz", model)
    (copy / artifacts.MANIFEST).write_text(json.dumps(man))
    with pytest.raises(artifacts.ArtifactError, match="no shipped agent"):
        artifacts.agent("position:dtw", 0, copy)



def _check_agents(root, scene, kwargs: dict) -> list[str]:
    """Load every agent an artifact folder holds on its scene, check it was trained with the scene's options
    ``kwargs`` and acts; return the slots."""
    slots = artifacts.shipped_slots(root)
    for slot in slots:
        for seed in artifacts.shipped_seeds(slot, root):
            policy = runs.load(slot, artifacts.agent(slot, seed, root, scene_hash=scene.scene_hash)).policy
            assert {k: policy.meta["config"][k] for k in kwargs} == kwargs
            assert policy(np.zeros(policy.obs_size)).shape == (policy.action_size,)
    return slots


@pytest.mark.parametrize("root", list(SCENES), ids=lambda p: p.name)
def test_other_scene_artifacts_verify(root, model, tmp_path):
    """``artifacts/authors``: the goal sets and agents trained on the authors' mesh and grasp verify against
    that scene only; its goal sets are used from the folder, and ``eval.py`` evaluates its agents on that scene
    and refuses them on the default one."""
    scene = sim.load(**SCENES[root])
    man = artifacts.verify(root, scene_hash=scene.scene_hash)
    assert man["scene_args"] == [f"{k}={v}" for k, v in SCENES[root].items()]
    with pytest.raises(artifacts.ArtifactError, match="made on scene"):
        artifacts.verify(root, scene_hash=model.scene_hash)
    for name in goals.SETS:
        n = goals.VAL_N_PER_ZETA if name == "val" else 125
        assert len(goals.load(goals.set_path(name, scene, 0, n, "paths", root / "goals"), scene)) == 8 * n
    assert {"orientation", "position:max"} <= set(_check_agents(root, scene, SCENES[root]))
    cache = tmp_path / "cache"
    argv = ["--compare", "multiac6", "--artifacts", str(root), "--sets", "seen", "--goals-per-set", "4",
            "--seeds", "0", "--no-pictures", "--no-progress", "--out", str(tmp_path / "eval")]
    scene_argv = [a for k, v in SCENES[root].items() for a in (f"--{k}", v)]
    env = {**os.environ, "MJX_DLO_CACHE": str(cache)}
    r = subprocess.run([sys.executable, "eval.py", *argv], cwd=ROOT, env=env, capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 2 and "made on scene" in r.stderr, r.stderr[-2000:]
    r = subprocess.run([sys.executable, "eval.py", *argv, *scene_argv], cwd=ROOT, env=env, capture_output=True,
                       text=True, timeout=1200)
    assert r.returncode == 0, r.stderr[-3000:]
    assert not (cache / "goals").exists()  # the folder's goal sets were used
    rows = [x for x in csv.DictReader(open(tmp_path / "eval" / "compare.csv")) if x["source"] == "ours"]
    assert {x["agent"] for x in rows} == {"multiac6"} and all(int(x["n"]) == 4 for x in rows), rows
    title = (tmp_path / "eval" / "compare.md").read_text().splitlines()[0]
    assert title.endswith("(" + ", ".join(f"{k}={v}" for k, v in SCENES[root].items()) + ")"), title


@pytest.mark.parametrize("root", list(TRANSFER), ids=lambda p: p.name)
def test_transfer_goal_sets_verify(root, model):
    """``artifacts/3x33`` and ``artifacts/fine``: the goal sets of the transfer tables verify against their scene
    only, hold the sets those tables evaluate, and ``eval.py`` accepts them as ``--goal-folder`` on that scene
    and refuses them on another (it would otherwise generate the other scene's sets into the folder); the agents
    trained on that bar load and were trained on it."""
    kwargs, sets = TRANSFER[root]
    scene = sim.load(**kwargs)
    man = artifacts.verify(root, scene_hash=scene.scene_hash)
    assert man["scene_args"] == [f"{k}={v}" for k, v in kwargs.items()]
    for name, n in sets.items():
        assert len(goals.load(goals.set_path(name, scene, 0, n, "paths", root / "goals"), scene)) == 8 * n
    cli.check_goal_folder(root / "goals", scene.scene_hash)
    with pytest.raises(artifacts.ArtifactError, match="made on scene"):
        cli.check_goal_folder(root / "goals", model.scene_hash)
    _check_agents(root, scene, kwargs)  # the agents trained on that bar, where the folder holds some


def test_write_manifest_seals_a_folder_of_goal_sets(tmp_path, model, capsys):
    """``python -m mjx_dlo.artifacts --root R --write-manifest --mesh M``: the folder verifies against scene M
    afterwards, a file changed after it is reported corrupt (also by ``eval.py --goal-folder R/goals``), and
    the package's own folder or a missing one is refused."""
    other = sim.load(mesh="3x5")
    root = tmp_path / "art"
    rest = np.asarray(sim.features(other, sim.init(other)))
    path = goals.set_path("seen", other, 0, 1, "paths", root / "goals")
    goals.save(path, goals.goal_set(np.repeat(rest[None], 8, 0), workspace.ZETAS), other, {"test": True})
    assert artifacts.main(["--root", str(root), "--write-manifest", "--mesh", "3x5"]) == 0
    assert "1 files verified" in capsys.readouterr().out
    man = artifacts.verify(root, scene_hash=other.scene_hash)
    assert man["scene_args"] == ["mesh=3x5"] and list(man["files"]) == [f"goals/{path.name}"]
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    argv = ["--compare", "multiac6*", "--mesh", "3x5", "--transfer", "--goal-folder", str(root / "goals"),
            "--no-progress"]
    assert cli.main(argv) == 2
    assert "is corrupt" in capsys.readouterr().err
    assert artifacts.main(["--root", str(artifacts.ROOT), "--write-manifest"]) == 2
    assert "reproduce writes its manifest" in capsys.readouterr().out
    assert artifacts.main(["--root", str(tmp_path / "nope"), "--write-manifest"]) == 2
    assert "no artifact folder" in capsys.readouterr().out
