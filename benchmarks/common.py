"""What the benchmarks share: the random TCP walk they all command, the host-device flags and mesh of the
multi-device rows, and the named option sets of the JAX engine. Every benchmark script imports from here and
from no other benchmark it could be imported by.
"""

from __future__ import annotations

import os

import numpy as np

POSE_LOW = np.array([0.404, -0.325, 0.221])
POSE_HIGH = np.array([0.604, 0.325, 0.521])
HOME_TCP = np.array([0.5545, 0.0, 0.5211])
DOWN = np.array([0.0, 1.0, 0.0, 0.0])  # wxyz of R_x(pi): TCP pointing down


#: The walk's largest step per axis, m: the position agent's largest action.
MAX_STEP = 0.045


def commands(n_env: int, n_steps: int, seed: int = 0, max_step: float = MAX_STEP) -> np.ndarray:
    """(n_steps, n_env, 3) TCP targets: a random walk of steps up to ``max_step`` (m) per axis inside the pose
    box. A smaller ``max_step`` scales the same draws, so the walk keeps its directions."""
    rng = np.random.default_rng(seed)
    pos = np.broadcast_to(HOME_TCP, (n_env, 3)).copy()
    out = []
    for _ in range(n_steps):
        pos = np.clip(pos + max_step / MAX_STEP * rng.uniform(-MAX_STEP, MAX_STEP, pos.shape), POSE_LOW, POSE_HIGH)
        out.append(pos.copy())
    return np.stack(out)


def host_devices_flag(devices: int) -> str:
    """The ``XLA_FLAGS`` entry that gives JAX ``devices`` host (CPU) devices; set before JAX starts."""
    return f"--xla_force_host_platform_device_count={devices}"


def xla_flags_with_host_devices(devices: int) -> str:
    """This process's ``XLA_FLAGS`` with :func:`host_devices_flag` added: the value to set before JAX starts
    (here or in a worker), keeping the user's own flags."""
    return f"{os.environ.get('XLA_FLAGS', '')} {host_devices_flag(devices)}".strip()


def env_mesh(devices: int):
    """(mesh, put): a 1-D mesh over the first ``devices`` devices (None for one) and a function that places an
    array (or a pytree of them) with its leading (environment) axis split over it."""
    import jax
    import jax.numpy as jnp

    if devices <= 1:
        return None, lambda a: jax.tree.map(jnp.asarray, a)
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    mesh = Mesh(np.array(jax.devices()[:devices]), ("env",))
    shard = NamedSharding(mesh, PartitionSpec("env"))
    return mesh, lambda a: jax.device_put(jax.tree.map(jnp.asarray, a), shard)


def mesh_params(mesh: str) -> dict:
    """``NxL`` or a mesh name (``paper``, ``fine``) -> the scene overrides of that bar mesh (``section_nodes=N,
    layers=L``; ``sim.load(**...)``, :func:`mjx_dlo.sim.scene.mesh_overrides`)."""
    from mjx_dlo.sim.scene import mesh_overrides

    return mesh_overrides(mesh)


def check_mesh(mesh: str) -> str:
    """An argparse type: ``mesh`` if it reads as ``NxL`` with valid scene parameters, else an argparse error."""
    import argparse
    import dataclasses

    from mjx_dlo.sim.scene import SceneParams

    try:
        dataclasses.replace(SceneParams(), **mesh_params(mesh)).resolved()
    except ValueError as e:
        raise argparse.ArgumentTypeError(f"{mesh!r}: expected a mesh name or NxL, e.g. fine or 3x33 ({e})") from None
    return mesh


#: The names of :func:`settles` (listed here so that argument parsers need not import JAX).
SETTLES = ("default", "converged", "substep-1.25cm")


def settles() -> dict:
    """The named control-step options (``sim.Options``, ``--settle``): the defaults; ``converged``,
    :data:`sim.CONVERGED_PATH` (every intermediate equilibrium converged, the reference path);
    ``substep-1.25cm``, one Newton iteration per intermediate sub-step of 1.25 cm with its two steps at the
    same pose, the default path without chord steps along it. So ``default`` against ``substep-1.25cm`` is
    what the chord path saves, and ``substep-1.25cm`` against ``converged`` what one iteration per
    intermediate sub-step saves. Options only: all three take the same Newton step and line search
    (``statics.newton_move``)."""
    from mjx_dlo import sim

    return {"default": sim.Options(), "converged": sim.CONVERGED_PATH,
            "substep-1.25cm": sim.Options(max_substep=0.0125, chord=1, chord_path=False)}
