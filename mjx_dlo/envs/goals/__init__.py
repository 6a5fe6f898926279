"""Goal-shape datasets: generated with our simulator, stored as versioned ``.npz`` files, or given by users.

A goal is the 4 feature points of a settled bar, with the gripper orientation zeta it was made with, the
TCP pose and the TCP path that made it. Generation (default procedure ``paths``): for each zeta, start where
an episode starts (home, gripper oriented to zeta, settled), move the TCP through random waypoints in the
goal box to a random target, in control steps of at most 4.5 cm per axis (the paper's action limit),
settle, record. Every goal is thus reachable from an episode's start by the recorded path. The paper's
procedure (``sequential``: one chain of random targets per zeta, no reset between samples) is an option.

Sets: ``seen`` (small goal boxes, the training set), ``unseen`` (medium), ``large`` (the pose box), 8 zetas x
125 goals each; ``seen_flat``, ``unseen_flat``, ``large_flat``: the zeta = 0 sets of the authors' AC3 / AC6 protocol
(1000 goals each); ``val``: the validation set (:data:`VAL_N_PER_ZETA` goals per orientation in the large
boxes, disjoint from the test sets), on which recipes are chosen. The sets of the default scene ship with the
package (:data:`SHIPPED`); ``python -m mjx_dlo.envs.goals generate`` makes them (``--mesh`` / ``--attachment``:
those of another scene), and :func:`load_or_generate` makes any other set on first use into the cache folder
(``$MJX_DLO_CACHE`` or ``~/.cache/mjx_dlo``).
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import os
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from mjx_dlo import sim
from mjx_dlo.envs import workspace
from mjx_dlo.sim.options import Options
from mjx_dlo.sim.scene import SceneModel
from mjx_dlo.version import SIM_VERSION

FORMAT_VERSION = 1
#: Largest TCP move per control step and axis, m (the paper's action scale, 0.003 * 15).
ACTION_SCALE = 0.045

SETS = {
    # name: (goal box size, orientations)
    "seen": ("small", "zeta"),
    "unseen": ("medium", "zeta"),
    "large": ("large", "zeta"),
    "seen_flat": ("small", "flat"),
    "unseen_flat": ("medium", "flat"),
    "large_flat": ("large", "flat"),
    "val": ("large", "zeta"),
}
#: Goals per orientation of the validation set ``val`` (8 x 32 = 256 goals in the large goal boxes, drawn from
#: their own random stream): recipes and hyper-parameters are chosen on it, never on the test sets.
VAL_N_PER_ZETA = 32


@struct.dataclass
class GoalSet:
    """N goal shapes (a pytree of arrays; index it with ``jax.tree.map(lambda a: a[i], goals)``).

    Attributes:
      points: (N, 4, 3) feature points, m.
      zeta: (N, 2) gripper orientation (rotations about the TCP x and y axes), rad.
      tcp_pos: (N, 3) TCP position that made the goal, m (NaN when unknown, e.g. user goals).
      tcp_quat: (N, 4) TCP orientation, wxyz (NaN when unknown).
      path: (N, L, 3) commanded TCP positions of the control steps from the episode start (NaN if unknown);
        steps past ``path_len`` repeat the last one.
      path_len: (N,) int32 number of control steps of the path.
    """

    points: jax.Array
    zeta: jax.Array
    tcp_pos: jax.Array
    tcp_quat: jax.Array
    path: jax.Array
    path_len: jax.Array

    def __len__(self) -> int:
        return int(self.points.shape[0])


def goal_set(points, zeta=None, tcp_pos=None, tcp_quat=None, path=None, path_len=None) -> GoalSet:
    """A :class:`GoalSet` from user data: ``points`` (N, 4, 3) m, ``zeta`` (N, 2) rad (default 0).

    Raises ValueError on wrong shapes or non-finite points.
    """
    points = np.asarray(points, np.float64)
    if points.ndim != 3 or points.shape[1:] != (4, 3):
        raise ValueError(f"goal points must have shape (N, 4, 3), got {points.shape}")
    if not np.all(np.isfinite(points)):
        raise ValueError("goal points contain NaN or inf")
    n = points.shape[0]
    zeta = np.zeros((n, 2)) if zeta is None else np.asarray(zeta, np.float64)
    if zeta.shape != (n, 2):
        raise ValueError(f"zeta must have shape ({n}, 2), got {zeta.shape}")
    nan = lambda *s: np.full(s, np.nan)  # noqa: E731
    tcp_pos = nan(n, 3) if tcp_pos is None else np.asarray(tcp_pos, np.float64)
    tcp_quat = nan(n, 4) if tcp_quat is None else np.asarray(tcp_quat, np.float64)
    path = nan(n, 1, 3) if path is None else np.asarray(path, np.float64)
    path_len = np.zeros(n, np.int32) if path_len is None else np.asarray(path_len, np.int32)
    return GoalSet(*(jnp.asarray(a) for a in (points, zeta, tcp_pos, tcp_quat, path, path_len)))


# --------------------------------------------------------------------------- files


def save(path: str | Path, goals: GoalSet, model: SceneModel, meta: dict) -> Path:
    """Write a goal set as ``.npz`` (no pickle) with the format version, the simulator version, the scene hash,
    the control-step options it was made with (``model.opt``) and the generation parameters ``meta``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npz")
    arrays = {f.name: np.asarray(getattr(goals, f.name)) for f in dataclasses.fields(GoalSet)}
    np.savez_compressed(tmp, format_version=FORMAT_VERSION, sim_version=SIM_VERSION, scene_hash=model.scene_hash,
             options=json.dumps(model.opt.asdict(), sort_keys=True), meta=json.dumps(meta, sort_keys=True), **arrays)
    os.replace(tmp, path)  # atomic: an interrupted write never leaves a half file under the real name
    return path


def load(path: str | Path, model: SceneModel | None = None) -> GoalSet:
    """Read a goal set file; with ``model``, check it was made on that scene with its options (``model.opt``; a
    file that records none was made with the defaults).

    Raises FileNotFoundError, or ValueError for a corrupt file, another format version, another simulator
    version (:data:`mjx_dlo.version.SIM_VERSION`), another scene or other control-step options.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"goal set file not found: {path}")
    try:
        with np.load(path, allow_pickle=False) as f:
            data = {k: f[k] for k in f.files}
    except Exception as err:  # zipfile / numpy errors on a corrupt file
        raise ValueError(f"cannot read goal set {path}: corrupt or not an .npz file ({err})") from err
    need = {"format_version", "scene_hash", *(f.name for f in dataclasses.fields(GoalSet))}
    if missing := need - set(data):
        raise ValueError(f"goal set {path} is missing {sorted(missing)}: not a mjx_dlo goal file")
    if int(data["format_version"]) != FORMAT_VERSION:
        raise ValueError(f"goal set {path} has format version {int(data['format_version'])}, "
                         f"this mjx_dlo reads version {FORMAT_VERSION}: regenerate it")
    made_by = int(data["sim_version"]) if "sim_version" in data else None
    if made_by != SIM_VERSION:
        raise ValueError(f"goal set {path} was made by simulator version {made_by}, this mjx_dlo is version "
                         f"{SIM_VERSION}: its shapes may differ; regenerate it (python -m mjx_dlo.envs.goals generate)")
    if model is not None and str(data["scene_hash"]) != model.scene_hash:
        raise ValueError(f"goal set {path} was made on another scene (hash {str(data['scene_hash'])[:12]}, "
                         f"this scene {model.scene_hash[:12]}): regenerate it for this scene")
    if model is not None:
        try:
            made_with = Options.from_dict(json.loads(str(data["options"]))) if "options" in data else Options()
        except (ValueError, TypeError) as err:
            raise ValueError(f"cannot read goal set {path}: its options are corrupt ({err})") from err
        if made_with != model.opt:
            raise ValueError(f"goal set {path} was made with other control-step options "
                             f"({made_with.changes(model.opt)}, this model {model.opt.changes(made_with)}): "
                             f"regenerate it with this model")
    return goal_set(data["points"], data["zeta"], data["tcp_pos"], data["tcp_quat"], data["path"],
                    data["path_len"])


def cache_dir() -> Path:
    """Where generated goal sets and compiled programs are cached: ``$MJX_DLO_CACHE`` or ``~/.cache/mjx_dlo``."""
    return Path(os.environ.get("MJX_DLO_CACHE", Path.home() / ".cache" / "mjx_dlo"))


def enable_compile_cache() -> None:
    """JAX's persistent compilation cache for the CLIs: ``$JAX_COMPILATION_CACHE_DIR``, default
    ``cache_dir() / "jax"``."""
    if not os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        jax.config.update("jax_compilation_cache_dir", str(cache_dir() / "jax"))


#: The goal sets that ship with the package (the paper's test sets and a validation set, on the default scene),
#: named as :func:`file_name` names a cached set; :func:`load_or_generate` looks here before the cache.
SHIPPED = Path(__file__).resolve().parents[2] / "pretrained" / "goals"


def set_path(name: str, model: SceneModel, seed: int, n_per_zeta: int, procedure: str,
             folder: str | Path | None = None) -> Path:
    """The file of a generated goal set: named by the scene, the procedure, the size, the seed, the simulator
    version (:data:`mjx_dlo.version.SIM_VERSION`) and the file format."""
    folder = Path(folder) if folder is not None else cache_dir() / "goals"
    return folder / file_name(name, model, seed, n_per_zeta, procedure)


def file_name(name: str, model: SceneModel, seed: int, n_per_zeta: int, procedure: str) -> str:
    """The file name of a generated goal set (see :func:`set_path`); control-step options other than the
    defaults add their hash (``-opt<hash>``)."""
    opt = "" if model.opt == Options() else f"-opt{options_hash(model.opt)}"
    return (f"{name}-{model.scene_hash[:12]}-{procedure}-n{n_per_zeta}-s{seed}{opt}-sim{SIM_VERSION}"
            f"-v{FORMAT_VERSION}.npz")


def options_hash(opt: Options) -> str:
    """12 hex digits of the sha256 of the options' sorted JSON: names the options in a file name."""
    return hashlib.sha256(json.dumps(opt.asdict(), sort_keys=True).encode()).hexdigest()[:12]


# --------------------------------------------------------------------------- generation


def start_state(model: SceneModel, zeta: jax.Array) -> sim.SimState:
    """Where an episode starts: the arm at home with the gripper turned to ``zeta`` (2,) rad, settled."""
    s = sim.init(model)
    return sim.move_tcp(model, s, s.tcp_pos, workspace.tcp_quat(zeta))


def _straight_steps(start: np.ndarray, waypoints: np.ndarray) -> list[np.ndarray]:
    """Control-step targets (each axis moves at most ACTION_SCALE) through the waypoints (k, 3)."""
    out, pos = [], np.asarray(start, float)
    for w in waypoints:
        n = max(1, int(np.ceil(np.max(np.abs(w - pos)) / ACTION_SCALE - 1e-9)))
        out += [pos + (w - pos) * (i + 1) / n for i in range(n)]
        pos = w
    return out


def pad_paths(paths: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Stack paths of control-step targets (each (k_i, 3)) into (n, max k_i, 3), each padded by repeating its
    last target (a control step that stays put); returns (paths, (n,) int32 lengths)."""
    length = max(len(p) for p in paths)
    arr = np.stack([np.concatenate([p, np.repeat(p[-1:], length - len(p), 0)]) for p in paths])
    return arr, np.array([len(p) for p in paths], np.int32)


def _paths(rng: np.random.Generator, start: np.ndarray, box: np.ndarray, n: int, waypoints: int):
    """n random paths (lists of (k, 3) targets) from ``start`` through ``waypoints - 1`` random points to a
    random target in box."""
    return [np.stack(_straight_steps(start, rng.uniform(box[0], box[1], (waypoints, 3)))) for _ in range(n)]


def _run_paths(model: SceneModel, starts: sim.SimState, quats: jax.Array, path: np.ndarray, chunk: int,
               bar=None):
    """Follow each path (n, L, 3) from its start state (batched, n) with control steps, ``chunk`` at a time;
    returns the final states.

    One compiled control step (:func:`_step_batch`) serves every path length, and the batches are padded to a
    power of two (at least :data:`MIN_BATCH`, at most ``chunk``) by repeating the last path, so that sets of
    different sizes and path lengths reuse a few programs: compiling one takes about 35 s on a 2-core CPU,
    running a control step on 64 paths about 0.2 s.
    """
    step = functools.partial(_step_batch, model)
    n = len(path)
    size = batch_size(n, chunk)
    outs = []
    for i in range(0, n, size):
        idx = np.minimum(np.arange(i, i + size), n - 1)
        take = min(size, n - i)
        s, q = _take((starts, quats), idx)
        for targets in np.swapaxes(path[idx], 0, 1):
            s = step(s, jnp.asarray(targets), q)
        outs.append(_take(s, np.arange(take)))
        if bar is not None:
            bar.update(take)
    return jax.tree.map(lambda *a: jnp.concatenate(a), *outs)


#: Smallest batch a goal-generation program is compiled for (the 8 orientations of the zeta sets).
MIN_BATCH = 8


def batch_size(n: int, chunk: int) -> int:
    """The batch the programs run ``n`` items in: the power of two >= n, at least MIN_BATCH, at most chunk."""
    return int(min(max(chunk, 1), max(MIN_BATCH, 1 << max(n - 1, 0).bit_length())))


def start_batch(n: int) -> int:
    """The batch :func:`start_states` runs ``n`` orientations in: n rounded up to a multiple of MIN_BATCH."""
    return -(-n // MIN_BATCH) * MIN_BATCH


def _take(tree, idx):
    """Index every leaf of a batched pytree."""
    return jax.tree.map(lambda a: a[idx], tree)


@jax.jit
def _step_batch(model: SceneModel, s: sim.SimState, targets: jax.Array, quats: jax.Array) -> sim.SimState:
    """One control step of a batch: states (n,), targets (n, 3), quats (n, 4) -> states (n,). The settles are
    packed by :func:`mjx_dlo.sim.move_tcp_batch` (equal to vmap of :func:`mjx_dlo.sim.move_tcp`). The model is
    an argument, so the program is compiled once per scene structure and batch size."""
    return sim.move_tcp_batch(model, s, targets, quats)


@jax.jit
def _start_batch(model: SceneModel, z: jax.Array) -> sim.SimState:
    return jax.vmap(lambda zi: start_state(model, zi))(z)


def start_states(model: SceneModel, zetas: np.ndarray) -> sim.SimState:
    """:func:`start_state` for several orientations (n, 2) at once (batched SimState); (n, 3) gripper angles
    (a z angle too) are taken as well, by the same compiled program (zetas get a zero z angle). The batch is
    padded to :func:`start_batch`, so that one program serves one orientation as well as eight."""
    z = np.asarray(zetas, np.float64).reshape(-1, np.shape(zetas)[-1])
    n = len(z)
    z = np.pad(z, ((0, start_batch(n) - n), (0, 3 - z.shape[1])))
    return _take(_start_batch(model, jnp.asarray(z)), np.arange(n))


def generate(
    model: SceneModel,
    name: str,
    *,
    n_per_zeta: int = 125,
    seed: int = 0,
    procedure: str = "paths",
    waypoints: int = 3,
    chunk: int = 128,
    progress: bool = True,
) -> GoalSet:
    """Generate goal set ``name`` (see :data:`SETS`). Deterministic from ``seed``.

    Args:
      n_per_zeta: goals per orientation (the flat sets use 8 x n_per_zeta goals at zeta = 0).
      procedure: ``paths`` (each goal by its own path from the episode start) or ``sequential`` (the paper's:
        one chain of random targets per orientation, without reset; each goal's path is then unknown).
      waypoints: points per random path (the last is the target).
      chunk: most goals simulated at once (packed settles); smaller sets run in a batch padded to a power
        of two (at least :data:`MIN_BATCH`), so that sets of any size and path length share a few
        compiled programs. ``sequential`` advances the chains of all orientations together.
    """
    if name not in SETS:
        raise ValueError(f"unknown goal set {name!r}; choose from {sorted(SETS)}")
    if procedure not in ("paths", "sequential"):
        raise ValueError(f"unknown procedure {procedure!r}; choose 'paths' or 'sequential'")
    from tqdm import tqdm

    size, kind = SETS[name]
    zetas = workspace.ZETAS if kind == "zeta" else np.zeros((1, 2))
    per = n_per_zeta if kind == "zeta" else 8 * n_per_zeta
    rng = np.random.default_rng([seed, list(SETS).index(name)])
    starts = start_states(model, zetas)
    quats = jax.vmap(workspace.tcp_quat)(jnp.asarray(zetas, jnp.float64))
    zeta_of = np.repeat(np.arange(len(zetas)), per)
    bar = tqdm(total=per * len(zetas), desc=f"goals {name}", unit="goal", disable=not progress)
    if procedure == "paths":
        path, plen = pad_paths([p for k, z in enumerate(zetas)
                                for p in _paths(rng, np.asarray(starts.tcp_pos[k]), workspace.goal_box(z, size), per,
                                                waypoints)])
        pick = jax.tree.map(lambda a: a[zeta_of], (starts, quats))
        states = _run_paths(model, pick[0], pick[1], path, chunk, bar)
    else:
        # The chains of all orientations advance together, target by target; each target's straight steps
        # are padded to the longest chain's by repeating its end (a control step that stays put).
        boxes_ = [workspace.goal_box(z, size) for z in zetas]
        targets = np.stack([rng.uniform(b[0], b[1], (per, 3)) for b in boxes_], axis=1)  # (per, zetas, 3)
        s, finals = starts, []
        for t in targets:
            path_j, _ = pad_paths([np.stack(_straight_steps(p, t_k[None]))
                                   for p, t_k in zip(np.asarray(s.tcp_pos), t, strict=True)])
            s = _run_paths(model, s, quats, path_j, chunk)
            finals.append(s)
            bar.update(len(zetas))
        order = np.arange(per * len(zetas)).reshape(per, len(zetas)).T.reshape(-1)  # zeta-major, as paths
        states = _take(jax.tree.map(lambda *a: jnp.concatenate(a), *finals), order)
        path, plen = np.full((len(zeta_of), 1, 3), np.nan), np.zeros(len(zeta_of), np.int32)
    bar.close()
    pts = jax.vmap(lambda s: sim.features(model, s))(states)
    return goal_set(pts, zetas[zeta_of], states.tcp_pos, states.tcp_quat, path, plen)


def load_or_generate(
    model: SceneModel, name: str, *, seed: int = 0, n_per_zeta: int = 125, procedure: str = "paths",
    folder: str | Path | None = None, progress: bool = True,
) -> GoalSet:
    """Goal set ``name``: the shipped file (:data:`SHIPPED`) when one matches the scene, the settings and the
    simulator version, else from the cache folder, generated (and saved) on first use."""
    shipped = SHIPPED / file_name(name, model, seed, n_per_zeta, procedure)
    if folder is None and shipped.is_file():
        return load(shipped, model)
    path = set_path(name, model, seed, n_per_zeta, procedure, folder)
    if path.is_file():
        return load(path, model)
    t0 = time.perf_counter()
    goals = generate(model, name, n_per_zeta=n_per_zeta, seed=seed, procedure=procedure, progress=progress)
    meta = {"name": name, "seed": seed, "n_per_zeta": n_per_zeta, "procedure": procedure, "sim_version": SIM_VERSION,
            "params": dataclasses.asdict(model.params), "options": model.opt.asdict(),
            "seconds": time.perf_counter() - t0}
    save(path, goals, model, meta)
    return goals


def resolve(
    model: SceneModel, goals: str | Path | GoalSet | None, *, seed: int = 0, n_per_zeta: int = 125,
    folder: str | Path | None = None, progress: bool = True,
) -> GoalSet:
    """A goal set from what a user names: a set name of :data:`SETS` (default ``seen``; shipped, cached or
    generated: :func:`load_or_generate`), an ``.npz`` file made on ``model`` (:func:`load`), or a
    :class:`GoalSet` (returned as it is)."""
    if goals is None:
        goals = "seen"
    if isinstance(goals, GoalSet):
        return goals
    if isinstance(goals, str) and goals in SETS:
        return load_or_generate(model, goals, seed=seed, n_per_zeta=n_per_zeta, folder=folder, progress=progress)
    if isinstance(goals, (str, Path)):
        if isinstance(goals, str) and not goals.endswith(".npz") and not Path(goals).exists():
            raise ValueError(f"unknown goal set {goals!r}: not a set name ({sorted(SETS)}) nor a file")
        return load(goals, model)
    raise TypeError(f"goals must be a set name, a path or a GoalSet, got {type(goals).__name__}")
