"""The agents and goal sets that ship with the package (``mjx_dlo/pretrained/``), checked before use.

Layout::

    mjx_dlo/pretrained/
      manifest.json                      format, simulator version, scene hash, SHA-256 of every file
      goals/<set>-<scene>-...-sim<N>-v1.npz   the six test sets and the validation set (mjx_dlo.envs.goals)
      agents/<slot>/s<seed>/             one trained actor: policy.msgpack + meta.json (a loadable
                                         mjx_dlo.ddpg checkpoint without the training state), config.yaml,
                                         metrics.csv (training log) and curve.csv (validation success
                                         against transitions)

Slots are named as the evaluation names them (:mod:`mjx_dlo.evaluate.runs`): ``position:max`` is stored as
``agents/position-max``, ``orientation:one_shot`` as ``agents/orientation-one_shot``. Only actors ship (the
tables evaluate actors; a critic is as large again). :func:`verify` checks the manifest's format version, the
simulator version (:data:`mjx_dlo.version.SIM_VERSION`), the scene hash and every checksum, and raises
:class:`ArtifactError` saying how to rebuild (``python -m mjx_dlo.reproduce``) when one does not match.
``python -m mjx_dlo.artifacts`` lists and verifies what ships.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import json
import os
import shutil
from pathlib import Path

import numpy as np

from mjx_dlo.version import SIM_VERSION

ROOT = Path(__file__).parent / "pretrained"
FORMAT = "mjx_dlo.pretrained"
VERSION = 1
MANIFEST = "manifest.json"
#: Files of a shipped agent besides the checkpoint's policy.msgpack and meta.json.
AGENT_EXTRAS = ("config.yaml", "metrics.csv", "curve.csv")
#: Every agent the tables use, in the order they train and are shown.
SLOTS = ("orientation", "orientation:one_shot", "position:max", "ac6", "ac3", "position:mean", "position:sum")
REBUILD = "python -m mjx_dlo.reproduce"


class ArtifactError(ValueError):
    """A shipped artifact that cannot be used: missing, corrupt, or made by another simulator or scene."""


def slot_dir(slot: str) -> str:
    """The folder name of a slot: ``position:max`` -> ``position-max``."""
    return slot.replace(":", "-")


def dir_slot(name: str) -> str:
    """The slot of a folder name: ``position-max`` -> ``position:max``."""
    return name.replace("-", ":", 1)


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def read_manifest(root: Path = ROOT) -> dict:
    """The manifest of ``root``, checked for format and version (ArtifactError)."""
    path = Path(root) / MANIFEST
    if not path.is_file():
        raise ArtifactError(f"no shipped artifacts: {path} is missing; build them with {REBUILD}")
    try:
        man = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ArtifactError(f"{path} is corrupt ({e}); restore it from git or rebuild with {REBUILD}") from e
    if not isinstance(man, dict) or man.get("format") != FORMAT:
        raise ArtifactError(f"{path} is not a {FORMAT} manifest")
    if man.get("version") != VERSION:
        raise ArtifactError(f"{path} has format version {man.get('version')}, this mjx_dlo reads {VERSION}")
    return man


def verify(root: Path = ROOT, *, scene_hash: str | None = None, paths=None) -> dict:
    """Check the shipped artifacts (all, or the manifest entries under ``paths``); returns the manifest.

    Raises ArtifactError when the manifest is missing or of another format, when the artifacts were made by
    another simulator version or (``scene_hash`` given) on another scene, or when a file is missing or does
    not match its SHA-256.
    """
    root = Path(root)
    man = read_manifest(root)
    if man.get("sim_version") != SIM_VERSION:
        raise ArtifactError(f"the shipped artifacts in {root} were made by simulator version {man.get('sim_version')}"
                            f", this mjx_dlo is version {SIM_VERSION}: rebuild them with {REBUILD}")
    if scene_hash is not None and man.get("scene_hash") != scene_hash:
        raise ArtifactError(f"the shipped artifacts in {root} were made on scene {str(man.get('scene_hash'))[:12]}, "
                            f"not this one ({scene_hash[:12]}): rebuild them for this scene with {REBUILD}")
    for rel, digest in man.get("files", {}).items():
        if paths is not None and not any(rel == p or rel.startswith(p.rstrip("/") + "/") for p in paths):
            continue
        f = root / rel
        if not f.is_file():
            raise ArtifactError(f"shipped file {f} is missing; restore it from git or rebuild with {REBUILD}")
        if sha256(f) != digest:
            raise ArtifactError(f"shipped file {f} is corrupt (its SHA-256 differs from {MANIFEST}); restore it "
                                f"from git or rebuild with {REBUILD}")
    return man


def write_manifest(root: Path, scene_hash: str, extra: dict | None = None) -> Path:
    """Record every file under ``root`` (but the manifest) with its SHA-256, the simulator version and the scene."""
    root = Path(root)
    files = {p.relative_to(root).as_posix(): sha256(p) for p in sorted(root.rglob("*"))
             if p.is_file() and p.name != MANIFEST and "__pycache__" not in p.parts}
    man = {"format": FORMAT, "version": VERSION, "sim_version": SIM_VERSION, "scene_hash": scene_hash,
           **(extra or {}), "files": files}
    tmp = root / f".{MANIFEST}.tmp"
    tmp.write_text(json.dumps(man, indent=1, sort_keys=True) + "\n")
    os.replace(tmp, root / MANIFEST)
    return root / MANIFEST


def seal(root: Path, mesh: str = "paper", attachment: str = "top") -> Path:
    """Write the manifest of an artifact folder of scene ``sim.load(mesh=mesh, attachment=attachment)``
    (:func:`write_manifest`, naming the scene's ``train.py`` overrides); returns its path.

    Raises ArtifactError for a folder that does not exist, or for the package's own folder (:data:`ROOT`, the
    default scene's: ``python -m mjx_dlo.reproduce`` writes its manifest); ValueError for an unknown scene."""
    from mjx_dlo import sim
    from mjx_dlo.sim.scene import variant_args

    root = Path(root)
    if not root.is_dir():
        raise ArtifactError(f"no artifact folder at {root}")
    if root.resolve() == ROOT.resolve():
        raise ArtifactError(f"{ROOT} holds the default scene's artifacts; {REBUILD} writes its manifest")
    model = sim.load(mesh=mesh, attachment=attachment)
    return write_manifest(root, model.scene_hash, {"scene_args": variant_args(mesh, attachment)})


def agent_path(slot: str, seed: int, root: Path = ROOT) -> Path:
    return Path(root) / "agents" / slot_dir(slot) / f"s{int(seed)}"


def shipped_seeds(slot: str, root: Path = ROOT) -> list[int]:
    """The seeds of ``slot`` that ship (sorted)."""
    folder = Path(root) / "agents" / slot_dir(slot)
    if not folder.is_dir():
        return []
    return sorted(int(p.name[1:]) for p in folder.glob("s*") if p.name[1:].isdigit() and (p / "meta.json").is_file())


def shipped_slots(root: Path = ROOT) -> list[str]:
    folder = Path(root) / "agents"
    return sorted(dir_slot(p.name) for p in folder.glob("*") if p.is_dir()) if folder.is_dir() else []


def agent(slot: str, seed: int, root: Path = ROOT, *, scene_hash: str | None = None) -> Path:
    """The verified folder of the shipped agent ``slot`` / ``seed`` (loadable by
    :func:`mjx_dlo.ddpg.load_policy`); ArtifactError if it does not ship or does not verify."""
    path = agent_path(slot, seed, root)
    rel = path.relative_to(root).as_posix()
    man = verify(root, scene_hash=scene_hash, paths=[rel])
    if not any(k.startswith(rel + "/") for k in man.get("files", {})):
        raise ArtifactError(f"no shipped agent {slot} seed {seed} (in {path}); shipped: "
                            + (", ".join(f"{s} seeds {shipped_seeds(s, root)}" for s in shipped_slots(root)) or "none"))
    return path


def export_agent(run: Path, slot: str, seed: int, root: Path = ROOT, curve: Path | None = None) -> Path:
    """Export the final actor of run folder ``run`` (its newest checkpoint's policy as policy.msgpack and
    meta.json, the run's config.yaml and metrics.csv, and the validation ``curve``) into
    ``root/agents/<slot>/s<seed>``; the training state does not ship."""
    from mjx_dlo.ddpg import checkpoint as ckpt

    dest = agent_path(slot, seed, root)
    tmp = ckpt.export_policy(run, dest.with_name(f".tmp-{dest.name}"), sim_version=SIM_VERSION)
    for name in AGENT_EXTRAS[:2]:
        if (Path(run) / name).is_file():
            shutil.copy2(Path(run) / name, tmp / name)
    if curve is not None and Path(curve).is_file():
        shutil.copy2(curve, tmp / "curve.csv")
    shutil.rmtree(dest, ignore_errors=True)
    tmp.rename(dest)
    return dest


def curves_figure(root: Path, path: Path) -> Path | None:
    """Validation success against transitions, one panel per agent, the seeds' mean as a line and their range
    as a band, into ``path`` (PNG); None when no agent ships."""
    from matplotlib.figure import Figure

    slots = [s for s in SLOTS if shipped_seeds(s, root)]
    if not slots:
        return None
    fig = Figure(figsize=(3.2 * len(slots), 3.0), dpi=110)
    for i, slot in enumerate(slots):
        ax = fig.add_subplot(1, len(slots), i + 1)
        runs = []
        for k in shipped_seeds(slot, root):
            f = agent_path(slot, k, root) / "curve.csv"
            if f.is_file():
                with open(f, newline="") as fh:
                    rows = list(csv.DictReader(fh))
                runs.append((np.array([float(r["transitions"]) for r in rows]),
                             np.array([float(r["success"]) for r in rows])))
                ax.plot(runs[-1][0] / 1e6, runs[-1][1], color="C0", alpha=0.25, lw=0.8)
        if runs and all(len(r[0]) == len(runs[0][0]) for r in runs):
            x = runs[0][0] / 1e6
            y = np.stack([r[1] for r in runs])
            ax.fill_between(x, y.min(0), y.max(0), color="C0", alpha=0.2, label=f"{len(runs)} seeds: range")
            ax.plot(x, y.mean(0), color="C0", label="mean")
        ax.set_title(slot, fontsize=9)
        ax.set_xlabel("transitions (M)")
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
        if i == 0:
            ax.set_ylabel("validation success")
            ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, bbox_inches="tight")
    return path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m mjx_dlo.artifacts",
                                 description="List and verify the agents and goal sets that ship with mjx_dlo.")
    ap.add_argument("--root", default=str(ROOT), help=f"artifact folder (default {ROOT})")
    ap.add_argument("--curves", metavar="PNG", help="also plot the agents' validation success against transitions "
                                                    "(seeds as a band) into PNG")
    ap.add_argument("--write-manifest", action="store_true",
                    help="first record every file under --root (goal sets you generated, agents you exported) in "
                         "its manifest, for the scene of --mesh / --attachment")
    ap.add_argument("--mesh", default="paper", help="with --write-manifest: the scene's mesh (sim.load(mesh=...))")
    ap.add_argument("--attachment", default="top", help="with --write-manifest: the scene's attachment")
    args = ap.parse_args(argv)
    root = Path(args.root)
    if args.write_manifest:
        try:
            seal(root, args.mesh, args.attachment)
        except (ArtifactError, ValueError) as e:
            print(f"error: {e}")
            return 2
    try:
        man = verify(root)
    except ArtifactError as e:
        print(f"error: {e}")
        return 2
    scene = " ".join(man.get("scene_args") or []) or "the default scene"
    print(f"{root}: simulator version {man['sim_version']}, scene {man['scene_hash'][:12]} ({scene}), "
          f"{len(man['files'])} files verified")
    for slot in shipped_slots(root):
        print(f"  agent {slot}: seeds {shipped_seeds(slot, root)}")
    for f in sorted((root / "goals").glob("*.npz")):
        print(f"  goals {f.name}")
    if args.curves:
        print(f"learning curves: {curves_figure(root, Path(args.curves))}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
