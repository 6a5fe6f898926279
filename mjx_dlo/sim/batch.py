"""Many control steps at once: :func:`move_tcp_batch` packs the Newton iterations of the environments still
settling into chunks, optionally over a device mesh."""

from __future__ import annotations

import functools
import warnings

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, PartitionSpec

from mjx_dlo.sim import control
from mjx_dlo.sim.scene import SceneModel
from mjx_dlo.sim.types import SimState


@functools.partial(jax.jit, static_argnames=("chunk", "inner", "mesh", "max_batch"))
def move_tcp_batch(
    model: SceneModel,
    states: SimState,
    pos: jax.Array,
    quat: jax.Array,
    *,
    chunk: int = 64,
    inner: int = 1,
    mesh: Mesh | None = None,
    max_batch: int | None = None,
) -> SimState:
    """:func:`move_tcp` for a batch (leading axis of ``states``, ``pos`` (n, 3), ``quat`` (n, 4)), with the
    Newton iterations of the environments still settling packed into chunks.

    Equal to ``jax.vmap(move_tcp)`` (each environment takes exactly its own iterations) but faster for
    batches larger than ``chunk`` on a CPU: under plain ``vmap`` every environment pays for the iterations
    of the slowest (a buckling bar can take 3-4 times the mean). Here each round picks the first ``chunk``
    environments still iterating, runs ``inner`` Newton iterations on them (vmap, masked where finished)
    and writes them back, so the batch costs about its total iterations, not its size times the maximum,
    and a chunk's working set stays in cache. As the batch drains, a round takes the largest of
    :func:`chunk_sizes` that the environments still iterating fill, so that the last few stragglers do not
    pay for a full chunk each. ``inner=1`` (the default) repacks after every iteration: a round costs no more
    than the iterations in it, and a finished environment leaves its slot at once. (With 2, an environment
    that finishes after an odd count holds its slot for one more iteration: at 128 environments per device
    the rounds compute 11.7% more environment-iterations than are needed, against 6.2% with 1;
    ``benchmarks/RESULTS.md``, "Batching and packing".)
    Follows ``model.opt`` as :func:`move_tcp` does, and like it is compiled once per scene structure, options
    and batch size (``chunk``, ``inner``, ``mesh`` and ``max_batch`` are static), so eager calls in a Python loop
    reuse one program.

    ``mesh``: a 1-D device mesh to split the batch over (``jax.shard_map``): each device packs and settles
    its own share with no communication. On a CPU, ``XLA_FLAGS=--xla_force_host_platform_device_count=N``
    makes N host devices, one thread each; XLA runs these small operations on one core per device.
    On host (CPU) devices the chunk is capped at :data:`MAX_MESH_CHUNK`, with a warning (:func:`mesh_chunk`).

    ``max_batch``: settle at most this many environments at a time on each device, one slice after another
    (each slice packed as above; the result is the same). Default: :data:`MAX_MESH_BATCH` when ``mesh`` spans
    several host devices, where larger shares have hung XLA's CPU runtime; otherwise the whole batch at once.
    """
    if mesh is not None and mesh.size > 1:
        spec = PartitionSpec(mesh.axis_names[0])
        cap = max_batch if max_batch is not None else (MAX_MESH_BATCH if _host_devices(mesh) else None)
        local = functools.partial(_sliced, model, mesh_chunk(chunk, mesh), inner, cap)
        return jax.shard_map(local, mesh=mesh, in_specs=(spec, spec, spec), out_specs=spec, check_vma=False)(
            states, pos, quat)
    return _sliced(model, chunk, inner, max_batch, states, pos, quat)


def _sliced(model: SceneModel, chunk: int, inner: int, cap: int | None, states: SimState, pos, quat) -> SimState:
    """:func:`_packed` on slices of at most ``cap`` environments, one after another (``lax.map``): the batch
    is cut into k = ceil(n / cap) equal slices, padded with copies of the last environment (dropped after)."""
    if cap is not None and cap < 1:
        raise ValueError(f"max_batch must be at least 1, got {cap}")
    n = states.x.shape[0]
    if cap is None or n <= cap:
        return _packed(model, chunk, inner, states, pos, quat)
    k = -(-n // cap)
    m = -(-n // k)
    args = (states, pos, quat)
    if k * m > n:
        args = jax.tree.map(lambda a: jnp.concatenate([a, jnp.repeat(a[-1:], k * m - n, axis=0)]), args)
    args = jax.tree.map(lambda a: a.reshape(k, m, *a.shape[1:]), args)
    out = jax.lax.map(lambda a: _packed(model, chunk, inner, *a), args)
    return jax.tree.map(lambda a: a.reshape(k * m, *a.shape[2:])[:n], out)


def _packed(model: SceneModel, chunk: int, inner: int, states: SimState, pos, quat) -> SimState:
    """The body of :func:`move_tcp_batch` on one device."""
    n_env = states.x.shape[0]
    path = jax.vmap(lambda s, p, q: control.plan(model, s, p, q))(states, pos, quat)
    loops = jax.vmap(lambda s, pa: control.start(model, s, pa))(states, path)
    sizes = chunk_sizes(chunk, n_env)

    def masked(pa, lp):
        new, on = control.newton_body(model, pa)(lp), control.active(pa, lp)
        return jax.tree.map(lambda a, b: jnp.where(on, a, b), new, lp)

    def round_(size, rnd):
        loops, on = rnd  # on: (n_env,) bool, the environments still iterating
        idx = jnp.argsort(~on, stable=True)[:size].astype(jnp.int32)  # the active environments first
        sub_path, sub = jax.tree.map(lambda a: a[idx], (path, loops))
        sub = jax.lax.fori_loop(0, inner, lambda _, lp: jax.vmap(masked)(sub_path, lp), sub)
        loops = jax.tree.map(lambda a, b: a.at[idx].set(b), loops, sub)
        return loops, on.at[idx].set(jax.vmap(control.active)(sub_path, sub))

    # Rounds of the largest chunk while the environments still iterating fill it, then of the next smaller
    # one, down to the smallest, which runs until none is left (the active count only falls).
    rnd = (loops, jax.vmap(control.active)(path, loops))
    for size in reversed(sizes):
        least = size if size != sizes[0] else 1
        rnd = jax.lax.while_loop(lambda r, m=least: jnp.sum(r[1]) >= m, functools.partial(round_, size), rnd)
    return jax.vmap(lambda s, pa, lp: control.finish(model, s, pa, lp))(states, path, rnd[0])


#: Largest chunk :func:`move_tcp_batch` packs into on several host (CPU) devices. With 128, XLA's CPU runtime
#: hung on 2 host devices (every thread idle, the result never ready) in 5 of 5 runs, at 128 and at 256
#: environments per device; 64 ran every benchmark and 100 control steps in a row without a hang
#: (``benchmarks/RESULTS.md``, "Hangs of XLA's CPU runtime on host devices"). The cap is not a guarantee: a
#: variant of the block solve (matrix-vector products only) hung at 64 too. ``python -m benchmarks.devices``
#: checks a program for it, with a watchdog.
MAX_MESH_CHUNK = 64


#: Most environments :func:`move_tcp_batch` settles at a time on each of several host (CPU) devices. With 512
#: per device (1024 on 2 host devices, chunk 64) XLA's CPU runtime hung, every thread idle, in each of 8 runs
#: (with and without several XLA flags); 256 per device ran, and so did 512 and 1024 per device settled in
#: slices of 256 (``benchmarks/RESULTS.md``, "Hangs of XLA's CPU runtime on host devices").
MAX_MESH_BATCH = 256


def _host_devices(mesh: Mesh) -> bool:
    """``mesh`` spans several devices, all of them CPU (host) devices."""
    return mesh.size > 1 and all(d.platform == "cpu" for d in np.asarray(mesh.devices).reshape(-1))


def mesh_chunk(chunk: int, mesh: Mesh) -> int:
    """``chunk``, capped at :data:`MAX_MESH_CHUNK` (with a warning) when ``mesh`` spans several CPU devices."""
    if _host_devices(mesh) and chunk > MAX_MESH_CHUNK:
        warnings.warn(f"move_tcp_batch: chunk={chunk} on {mesh.size} host devices is capped at {MAX_MESH_CHUNK} "
                      "(larger chunks have hung XLA's CPU runtime; see sim.MAX_MESH_CHUNK)", stacklevel=3)
        return MAX_MESH_CHUNK
    return chunk


def chunk_sizes(chunk: int, n_env: int, levels: int = 4) -> tuple[int, ...]:
    """The chunk sizes :func:`move_tcp_batch` packs into, ascending: ``chunk`` (at most ``n_env``) halved
    ``levels - 1`` times, down to 1. A chunk of 64 costs about as much per environment and Newton iteration as
    one of 16 (measured: ``benchmarks/RESULTS.md``, "Batching and packing"), so the smaller sizes waste little
    on the stragglers."""
    top = max(1, min(chunk, n_env))
    return tuple(sorted({max(1, top >> k) for k in range(levels)}))
