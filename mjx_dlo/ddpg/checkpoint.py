"""Training checkpoints (orbax) and exported policies (one msgpack file), loaded back as a jitted ``act(obs)``.

A run's checkpoints live in ``<run>/checkpoints``, managed by ``orbax.checkpoint.CheckpointManager``: one step
folder ``<vector steps>/`` per save, written into a temporary folder and renamed (a crash leaves either the
previous checkpoints or the new complete one), the newest ``keep`` kept. Each step holds three items:

- ``state``: the whole training state (orbax's standard array format);
- ``policy``: the actor's parameters alone;
- ``meta``: JSON: format name and version, the environment (mode, observation and action sizes), the network
  sizes, the training config, counters, and a SHA-256 digest of each of the two trees (every leaf's dtype,
  shape and bytes in tree order), checked on restore.

An *exported policy* is a folder with ``policy.msgpack`` (flax msgpack of the actor's parameters) and
``meta.json`` (the checkpoint's meta, with the file's SHA-256 under ``files``): one small file a checksum
manifest covers, which is what ``mjx_dlo/pretrained`` ships and :func:`export_policy` writes. The step folders
``step-<n>`` of the format before orbax (version 1) share that layout: their policies load, their training state
does not resume.

    act = load_policy("outputs/orientation/run")      # a run folder (its latest checkpoint), a step, an export
    action = act(obs)                                 # (..., obs_size) float32 -> (..., action_size) in [-1, 1]
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import shutil
import uuid
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp
from flax import serialization

from mjx_dlo.ddpg.networks import Networks, make_networks

FORMAT = "mjx_dlo.ddpg"
VERSION = 2  # orbax checkpoints
EXPORT_VERSION = 1  # exported policies (and the step-<n> checkpoints before orbax)
POLICY, META = "policy.msgpack", "meta.json"
ITEMS = ("state", "policy", "meta")
LEGACY_PREFIX = "step-"


class CheckpointError(ValueError):
    """A checkpoint that cannot be used: missing, corrupt, of another format version, or for another setup."""


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _host(tree):
    """``tree`` with every leaf a numpy array (orbax refuses numpy scalars; 0-d arrays are fine)."""
    return jax.tree.map(np.asarray, jax.device_get(tree))


def _digest(tree) -> str:
    h = hashlib.sha256()
    for leaf in jax.tree.leaves(tree):
        a = np.ascontiguousarray(leaf)
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _manager(folder: Path, keep: int = 0, create: bool = False) -> ocp.CheckpointManager:
    handlers = {"state": ocp.StandardCheckpointHandler(), "policy": ocp.StandardCheckpointHandler(),
                "meta": ocp.JsonCheckpointHandler()}
    opts = ocp.CheckpointManagerOptions(max_to_keep=keep if keep > 0 else None, create=create,
                                        enable_async_checkpointing=False)
    return ocp.CheckpointManager(folder, options=opts, item_handlers=handlers)


def is_export(path: str | Path) -> bool:
    """Whether ``path`` is an exported policy (or a checkpoint of the format before orbax): a ``meta.json`` folder."""
    return (Path(path) / META).is_file()


def _is_step(path: Path) -> bool:
    return path.name.isdigit() and (path / "meta").is_dir()


def save(folder: str | Path, step: int, state, actor_params, meta: dict, keep: int = 0) -> Path:
    """Write checkpoint ``folder/<step>`` (atomic), keeping the newest ``keep`` (<= 0: all); returns its path.

    ``meta``: JSON-able extras. A step saved already is left as it is (the same step is the same state)."""
    folder = Path(folder).absolute()
    state, policy = _host(state), _host(actor_params)
    info = {"format": FORMAT, "version": VERSION, "step": int(step), **meta,
            "digest": {"state": _digest(state), "policy": _digest(policy)}}
    with _manager(folder, keep, create=True) as m:
        m.save(int(step), args=ocp.args.Composite(state=ocp.args.StandardSave(state),
                                                  policy=ocp.args.StandardSave(policy),
                                                  meta=ocp.args.JsonSave(info)))
        m.wait_until_finished()
    return folder / str(int(step))


def _step_of(path: Path) -> int:
    return int(path.name[len(LEGACY_PREFIX):] if path.name.startswith(LEGACY_PREFIX) else path.name)


def checkpoints(folder: str | Path) -> list[Path]:
    """The complete checkpoints in ``folder``, oldest first (orbax steps, and step-<n> folders of version 1), as
    absolute paths (orbax reads an item's metadata only through an absolute path)."""
    folder = Path(folder).absolute()
    if not folder.is_dir():
        return []
    found = [p for p in folder.iterdir() if p.is_dir() and (_is_step(p) or (p.name.startswith(LEGACY_PREFIX)
                                                                            and is_export(p)))]
    return sorted(found, key=_step_of)


def resolve(path: str | Path) -> Path:
    """A checkpoint from a checkpoint, an exported policy, a folder of checkpoints, or a run folder (absolute:
    orbax reads an item's metadata only through an absolute path, and silently finds none through a relative one)."""
    path = Path(path).absolute()
    if is_export(path) or _is_step(path):
        return path
    for folder in (path, path / "checkpoints"):
        found = checkpoints(folder)
        if found:
            return found[-1]
    raise CheckpointError(f"no checkpoint at {path} (expected an orbax step folder or {META} there, or "
                          f"checkpoints in it or in {path / 'checkpoints'})")


def saved_at(path: str | Path) -> float:
    """When checkpoint ``path`` was written (seconds since the epoch, from the file system)."""
    path = resolve(path)
    return (path / META if is_export(path) else path).stat().st_mtime


def _orbax_error(path: Path, what: str, e: Exception) -> CheckpointError:
    return CheckpointError(f"checkpoint {path} is corrupt: cannot read its {what} ({str(e).splitlines()[0][:300]})")


def read_meta(path: str | Path) -> dict:
    """The meta of a checkpoint or exported policy, checked for the format name and version."""
    path = resolve(path)
    if is_export(path):
        try:
            meta = json.loads((path / META).read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            raise CheckpointError(f"checkpoint {path} is corrupt: cannot read {META} ({e})") from e
        want = EXPORT_VERSION
    else:
        try:
            with ocp.Checkpointer(ocp.JsonCheckpointHandler()) as c:
                meta = c.restore(path / "meta")
        except Exception as e:  # orbax and tensorstore raise several types
            raise _orbax_error(path, "meta", e) from e
        want = VERSION
    if not isinstance(meta, dict):
        raise CheckpointError(f"checkpoint {path} is corrupt: its meta is not an object")
    if meta.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not a {FORMAT} checkpoint (format {meta.get('format')!r})")
    if meta.get("version") != want:
        raise CheckpointError(f"checkpoint {path} has format version {meta.get('version')}, this code reads "
                              f"version {want} here")
    return meta


def _name(k) -> str:
    for attr in ("key", "name", "idx"):
        if hasattr(k, attr):
            return str(getattr(k, attr))
    return str(k)


def _paths(tree) -> dict[str, object]:
    return {".".join(_name(k) for k in kp): leaf for kp, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]}


def _check_layout(target, on_disk, where: str) -> None:
    """Every array of ``target`` is on disk with the same shape and dtype, and nothing else is."""
    want, got = _paths(target), _paths(on_disk)
    if want.keys() != got.keys():
        missing, extra = sorted(want.keys() - got.keys()), sorted(got.keys() - want.keys())
        raise CheckpointError(f"{where} does not match this training setup: arrays missing {missing[:5]}, "
                              f"unexpected {extra[:5]}")
    for k, w in want.items():
        (ws, wd), (gs, gd) = ((tuple(np.shape(a)), np.dtype(a.dtype)) for a in (w, got[k]))
        if (ws, wd) != (gs, gd):
            raise CheckpointError(f"{where} does not match this training setup: {k} has shape {gs} {gd}, "
                                  f"expected {ws} {wd}")


class _ItemMetadataNotice(logging.Filter):
    """Drops orbax's warning that an item folder has no ``_CHECKPOINT_METADATA``: a CheckpointManager writes that
    file once per step, not per item, so every item read alone would log it."""

    def filter(self, record: logging.LogRecord) -> bool:
        return not record.getMessage().startswith("Metadata file does not exist")


logging.getLogger("absl").addFilter(_ItemMetadataNotice())


def _restore_item(path: Path, item: str, target, meta: dict):
    """Item ``item`` of orbax step ``path`` in the structure of ``target``, checked against the meta's digest."""
    where = f"{'policy of ' if item == 'policy' else ''}checkpoint {path}"
    target = _host(target)
    try:
        with ocp.StandardCheckpointer() as c:  # one item alone: a corrupt state does not hide the policy
            _check_layout(target, c.metadata(path / item).item_metadata.tree, where)
            tree = c.restore(path / item, target)
    except CheckpointError:
        raise
    except Exception as e:
        raise _orbax_error(path, item, e) from e
    if _digest(tree) != meta.get("digest", {}).get(item):
        raise CheckpointError(f"checkpoint {path} is corrupt: its {item} does not match the SHA-256 digest in its "
                              f"meta")
    return tree


def restore(path: str | Path, target):
    """(state, meta): the training state of checkpoint ``path``, in the structure of ``target``.

    Raises CheckpointError when an item is missing or corrupt, when an array's shape or dtype differs, and for an
    exported policy or a checkpoint of the format before orbax (which hold no state this version resumes)."""
    path = resolve(path)
    if is_export(path):
        raise CheckpointError(f"{path} is an exported policy or a checkpoint of format version {EXPORT_VERSION} "
                              f"(before orbax): its policy loads (load_policy, eval.py --runs), but it cannot resume "
                              f"training; train into a new out folder")
    meta = read_meta(path)
    return _restore_item(path, "state", target, meta), meta


def _read_export(path: Path, meta: dict) -> dict:
    try:
        data = (path / POLICY).read_bytes()
    except OSError as e:
        raise CheckpointError(f"checkpoint {path} is incomplete: cannot read {POLICY} ({e})") from e
    if _sha256(data) != meta.get("files", {}).get(POLICY):
        raise CheckpointError(f"checkpoint {path} is corrupt: {POLICY} does not match its SHA-256 in {META}")
    try:
        return serialization.msgpack_restore(data)
    except Exception as e:  # msgpack raises several types
        raise CheckpointError(f"checkpoint {path} is corrupt: {POLICY} is not readable msgpack ({e})") from e


def _from_state_dict(target, state_dict, where: str):
    try:
        tree = serialization.from_state_dict(target, state_dict)
    except (KeyError, ValueError, TypeError) as e:
        raise CheckpointError(f"{where} does not match this training setup: {e}") from e
    _check_layout(target, jax.tree.map(np.asarray, tree), where)
    return tree


@dataclasses.dataclass(frozen=True, eq=False)
class Policy:
    """A saved actor: ``policy(obs)`` -> action, jitted. obs (..., obs_size) -> (..., action_size) in [-1, 1].

    Attributes: networks, params (the actor's), meta (the checkpoint's meta), mode (environment mode).
    """

    networks: Networks
    params: dict
    meta: dict
    _act: object = dataclasses.field(repr=False, compare=False, default=None)

    def __post_init__(self):
        if self._act is None:
            object.__setattr__(self, "_act", jax.jit(self.networks.act))

    @property
    def mode(self) -> str | None:
        return self.meta.get("env", {}).get("mode")

    @property
    def obs_size(self) -> int:
        return self.networks.obs_size

    @property
    def action_size(self) -> int:
        return self.networks.action_size

    def __call__(self, obs) -> jax.Array:
        obs = jnp.asarray(obs, jnp.float32)
        if obs.ndim < 1 or obs.shape[-1] != self.obs_size:
            raise ValueError(f"this policy ({self.mode}) takes observations of shape (..., {self.obs_size}), "
                             f"got {obs.shape}")
        return self._act(self.params, obs)


def load_policy(path: str | Path, *, mode: str | None = None, obs_size: int | None = None) -> Policy:
    """The actor of checkpoint ``path`` (a step, an exported policy, or a run folder: its latest checkpoint).

    ``mode`` / ``obs_size``, when given, are checked against the checkpoint's environment."""
    path = resolve(path)
    meta = read_meta(path)
    env, net = meta.get("env", {}), meta.get("networks", {})
    try:
        nets = make_networks(int(env["obs_size"]), int(env["action_size"]), tuple(net["hidden"]))
    except (KeyError, TypeError, ValueError) as e:
        raise CheckpointError(f"checkpoint {path} is corrupt: its meta lacks the network sizes ({e})") from e
    if mode is not None and env.get("mode") != mode:
        raise CheckpointError(f"checkpoint {path} is a {env.get('mode')!r} policy, not {mode!r}")
    if obs_size is not None and nets.obs_size != obs_size:
        raise CheckpointError(f"checkpoint {path} takes observations of size {nets.obs_size}, not {obs_size}")
    target = nets.init(jax.random.PRNGKey(0))[0]
    if is_export(path):
        params = _from_state_dict(target, _read_export(path, meta), f"policy of checkpoint {path}")
    else:
        params = _restore_item(path, "policy", target, meta)
    return Policy(networks=nets, params=params, meta=meta)


def export_policy(path: str | Path, dest: str | Path, **extra) -> Path:
    """Write the actor of checkpoint ``path`` as an exported policy folder ``dest`` (replaced atomically).

    ``extra``: keys added to its meta.json (e.g. ``sim_version``). Returns ``dest``."""
    policy = load_policy(path)
    meta = {k: v for k, v in policy.meta.items() if k not in ("digest", "files")}
    data = serialization.msgpack_serialize(serialization.to_state_dict(_host(policy.params)))
    meta.update(version=EXPORT_VERSION, files={POLICY: _sha256(data)}, **extra)
    dest = Path(dest)
    tmp = dest.with_name(f".tmp-{dest.name}-{uuid.uuid4().hex[:8]}")
    tmp.mkdir(parents=True)
    try:
        (tmp / POLICY).write_bytes(data)
        (tmp / META).write_text(json.dumps(meta, indent=1))
        shutil.rmtree(dest, ignore_errors=True)
        tmp.rename(dest)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return dest
