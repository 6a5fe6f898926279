"""Checkpoints without pickle, and saved policies loaded back as a jitted ``act(obs)``.

A checkpoint is a folder ``step-<vector steps>`` holding

- ``state.msgpack``: the whole training state (flax.serialization msgpack of its state dict);
- ``policy.msgpack``: the actor's parameters alone;
- ``meta.json``: format name and version, the environment (mode, observation and action sizes), the network
  sizes, the training config, counters and the SHA-256 of both files.

It is written into a temporary folder beside its final place and renamed, so a crash leaves either the
previous checkpoints or the new complete one. ``load_policy(path)`` rebuilds the actor from ``meta.json`` and
``policy.msgpack`` alone, without the training code's state.

    act = load_policy("outputs/orientation/run")      # a run folder (its latest checkpoint) or a checkpoint
    action = act(obs)                                 # (..., obs_size) float32 -> (..., action_size) in [-1, 1]
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shutil
import uuid
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from flax import serialization

from mjx_dlo.ddpg.networks import Networks, make_networks

FORMAT = "mjx_dlo.ddpg"
VERSION = 1
STATE, POLICY, META = "state.msgpack", "policy.msgpack", "meta.json"
PREFIX = "step-"


class CheckpointError(ValueError):
    """A checkpoint that cannot be used: missing, corrupt, of another format version, or for another setup."""


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _to_bytes(tree) -> bytes:
    return serialization.msgpack_serialize(jax.tree.map(np.asarray, serialization.to_state_dict(jax.device_get(tree))))


def save(folder: str | Path, step: int, state, actor_params, meta: dict) -> Path:
    """Write checkpoint ``folder/step-<step>`` atomically; returns its path. ``meta``: JSON-able extras."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    final = folder / f"{PREFIX}{int(step):010d}"
    tmp = folder / f".tmp-{final.name}-{uuid.uuid4().hex[:8]}"
    tmp.mkdir()
    try:
        blobs = {STATE: _to_bytes(state), POLICY: _to_bytes(actor_params)}
        for name, data in blobs.items():
            with open(tmp / name, "wb") as f:
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
        info = {"format": FORMAT, "version": VERSION, "step": int(step), **meta,
                "files": {name: _sha256(data) for name, data in blobs.items()}}
        (tmp / META).write_text(json.dumps(info, indent=1))
        if final.exists():  # the same step saved again (e.g. interrupted right after a periodic save)
            old = folder / f".old-{final.name}-{uuid.uuid4().hex[:8]}"
            final.rename(old)
            tmp.rename(final)
            shutil.rmtree(old, ignore_errors=True)
        else:
            tmp.rename(final)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return final


def checkpoints(folder: str | Path) -> list[Path]:
    """The complete checkpoints in ``folder``, oldest first."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    found = [p for p in folder.iterdir() if p.is_dir() and p.name.startswith(PREFIX) and (p / META).is_file()]
    return sorted(found, key=lambda p: p.name)


def prune(folder: str | Path, keep: int) -> None:
    """Delete all but the newest ``keep`` checkpoints (keep <= 0 keeps all)."""
    if keep > 0:
        for p in checkpoints(folder)[:-keep]:
            shutil.rmtree(p, ignore_errors=True)


def resolve(path: str | Path) -> Path:
    """A checkpoint folder from a checkpoint, a folder of checkpoints, or a run folder (``<run>/checkpoints``)."""
    path = Path(path)
    if (path / META).is_file():
        return path
    for folder in (path, path / "checkpoints"):
        found = checkpoints(folder)
        if found:
            return found[-1]
    raise CheckpointError(f"no checkpoint at {path} (expected {META} there, or {PREFIX}* folders in it or in "
                          f"{path / 'checkpoints'})")


def read_meta(path: str | Path) -> dict:
    """``meta.json`` of a checkpoint, checked for the format name and version."""
    path = resolve(path)
    try:
        meta = json.loads((path / META).read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise CheckpointError(f"checkpoint {path} is corrupt: cannot read {META} ({e})") from e
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not a {FORMAT} checkpoint (format {meta.get('format')!r})"
                              if isinstance(meta, dict) else f"checkpoint {path} is corrupt: {META} is not an object")
    if meta.get("version") != VERSION:
        raise CheckpointError(f"checkpoint {path} has format version {meta.get('version')}, this code reads "
                              f"version {VERSION}")
    return meta


def _read(path: Path, name: str, meta: dict) -> dict:
    try:
        data = (path / name).read_bytes()
    except OSError as e:
        raise CheckpointError(f"checkpoint {path} is incomplete: cannot read {name} ({e})") from e
    if _sha256(data) != meta.get("files", {}).get(name):
        raise CheckpointError(f"checkpoint {path} is corrupt: {name} does not match its SHA-256 in {META}")
    try:
        return serialization.msgpack_restore(data)
    except Exception as e:  # msgpack raises several types
        raise CheckpointError(f"checkpoint {path} is corrupt: {name} is not readable msgpack ({e})") from e


def _restore_into(target, state_dict, where: str):
    try:
        tree = serialization.from_state_dict(target, state_dict)
    except (KeyError, ValueError, TypeError) as e:
        raise CheckpointError(f"{where} does not match this training setup: {e}") from e
    want, _ = jax.tree_util.tree_flatten_with_path(target)
    got = jax.tree.leaves(tree)
    if len(want) != len(got):
        raise CheckpointError(f"{where} does not match this training setup: {len(got)} arrays, expected {len(want)}")
    for (kp, w), g in zip(want, got, strict=True):
        if np.shape(w) != np.shape(g) or jnp.asarray(w).dtype != np.asarray(g).dtype:
            raise CheckpointError(f"{where} does not match this training setup: {jax.tree_util.keystr(kp)} has "
                                  f"shape {np.shape(g)} {np.asarray(g).dtype}, expected {np.shape(w)} "
                                  f"{jnp.asarray(w).dtype}")
    return tree


def restore(path: str | Path, target):
    """(state, meta): the training state of checkpoint ``path``, in the structure of ``target``.

    Raises CheckpointError when a file is missing or corrupt or an array's shape or dtype differs."""
    path = resolve(path)
    meta = read_meta(path)
    return _restore_into(target, _read(path, STATE, meta), f"checkpoint {path}"), meta


@dataclasses.dataclass(frozen=True, eq=False)
class Policy:
    """A saved actor: ``policy(obs)`` -> action, jitted. obs (..., obs_size) -> (..., action_size) in [-1, 1].

    Attributes: networks, params (the actor's), meta (the checkpoint's meta.json), mode (environment mode).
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
    """The actor of checkpoint ``path`` (a checkpoint, or a run folder: its latest checkpoint).

    ``mode`` / ``obs_size``, when given, are checked against the checkpoint's environment."""
    path = resolve(path)
    meta = read_meta(path)
    env, net = meta.get("env", {}), meta.get("networks", {})
    try:
        nets = make_networks(int(env["obs_size"]), int(env["action_size"]), tuple(net["hidden"]))
    except (KeyError, TypeError, ValueError) as e:
        raise CheckpointError(f"checkpoint {path} is corrupt: {META} lacks the network sizes ({e})") from e
    if mode is not None and env.get("mode") != mode:
        raise CheckpointError(f"checkpoint {path} is a {env.get('mode')!r} policy, not {mode!r}")
    if obs_size is not None and nets.obs_size != obs_size:
        raise CheckpointError(f"checkpoint {path} takes observations of size {nets.obs_size}, not {obs_size}")
    target = nets.init(jax.random.PRNGKey(0))[0]
    params = _restore_into(target, _read(path, POLICY, meta), f"policy of checkpoint {path}")
    return Policy(networks=nets, params=params, meta=meta)
