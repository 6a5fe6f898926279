"""The simulator's public API: load a scene, move the gripper, read the bar's feature points.

    model = sim.load()                         # or sim.load(length=1.2, young=0.59e6, ...)
    state = sim.init(model)                    # bar at rest, arm at home (TCP pointing down)
    state = sim.move_tcp(model, state, pos, quat)   # the paper's control step; jit / vmap-able
    points = sim.features(model, state)        # (4, 3) m
    ref = sim.MujocoBackend(model)             # the same calls on MuJoCo's C engine (numpy)

A control step (the paper's "move, then settle until still") is quasi-static: the arm's IK solves for the
commanded TCP pose (a command it cannot follow is rejected and reported, the state kept), the gripper moves
along the straight joint-space path to it in sub-steps of at most ``max_substep`` metres /
``max_subrot`` radians at the TCP, and after each sub-step the bar is moved toward static equilibrium by
Newton iterations (:func:`mjx_dlo.flex.newton_step`), warm-started from the last sub-step's equilibrium,
so the bar follows the equilibrium branch the path leads it along (the side a compressed bar buckles to depends
on the path). The last sub-step ends in equilibrium, converged to ``xtol`` and ``ftol``.
"""

from __future__ import annotations

import functools
import warnings
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from jax.sharding import Mesh, PartitionSpec

from mjx_dlo import flex, robot, scene
from mjx_dlo.mujoco_backend import MujocoBackend
from mjx_dlo.options import CONVERGED_PATH, MAX_SUBROT, MAX_SUBSTEP, Options  # noqa: F401 (re-exported)
from mjx_dlo.scene import SceneModel, SceneParams
from mjx_dlo.simstate import (  # re-exported: the state both engines share
    REASONS,
    SimState,
    check_command,
    joint_path_substeps,
)
from mjx_dlo.transforms import mat_to_quat


def load(params: SceneParams | None = None, *, opt: Options | None = None, **overrides) -> SceneModel:
    """Compile the default scene or a variant (see :class:`mjx_dlo.scene.SceneParams`), with the control step's
    options ``opt`` (default :class:`Options`; ``model.replace(opt=...)`` changes them later)."""
    return scene.load(params, opt=opt, **overrides)


def init(model: SceneModel) -> SimState:
    """The bar at rest, held straight, the arm at home (TCP pointing down)."""
    fm = model.flex
    pos, rot = robot.tcp_pose(model.arm, model.home_q)
    return SimState(
        x=fm.x0,
        v=jnp.zeros_like(fm.x0),
        q=model.home_q,
        tcp_pos=pos,
        tcp_quat=mat_to_quat(rot),
        rejected=jnp.zeros((), bool),
        reason=jnp.zeros((), jnp.int32),
        diverged=jnp.zeros((), bool),
        iterations=jnp.zeros((), jnp.int32),
        residual=jnp.zeros((), jnp.float64),
    )


def features(model: SceneModel, state: SimState) -> jax.Array:
    """The 4 feature points (4, 3), m, of the bar in ``state``."""
    return scene.feature_points(model, state.x)


@jax.jit
def settle(model: SceneModel, state: SimState) -> SimState:
    """Bring the bar to static equilibrium with the gripper where it is (e.g. after editing ``x``).

    Compiled once per scene structure (the model is an argument of the jitted function), also when called eagerly
    in a Python loop."""
    pos, rot = robot.tcp_pose(model.arm, state.q)
    x, info = flex.solve_static(model.flex, state.x, scene.held_positions(model, pos, rot))
    return state.replace(x=x, v=jnp.zeros_like(x), iterations=info.iterations, residual=info.residual)


@jax.jit
def move_tcp(model: SceneModel, state: SimState, pos: jax.Array, quat: jax.Array) -> SimState:
    """The paper's control step: move the TCP to ``pos`` (3,) m, ``quat`` (4,) wxyz, and let the bar settle.

    Pure and jit / vmap-able. Follows the model's options ``model.opt`` (:class:`Options`; for another path,
    ``move_tcp(model.replace(opt=CONVERGED_PATH), ...)``). Compiled once per scene structure and options (the
    model's arrays are arguments of the jitted function, not constants; the options are hashed by value), so
    eager calls in a Python loop reuse one program. A command the arm cannot follow (joint limits, IK error
    over 1 cm, non-finite input), or one after which no equilibrium is found, leaves the state as it was with
    ``rejected`` set and ``reason`` saying why (:data:`REASONS`); ``diverged`` flags a non-finite bar.

    The path is followed by one flat loop of Newton iterations (:func:`mjx_dlo.flex.newton_step`: one
    factorisation of the Hessian, then 1 + ``chord`` steps with it), so that under ``vmap`` the batch costs as
    many iterations as its slowest member. A sub-step ends when a step is shorter than ``xtol_path`` (by
    default 1 m, so after one successful step: a predictor-corrector path), and the state at the next is
    predicted by extrapolating the last two (the first by carrying the gripper's motion down the bar with a
    weight growing linearly from 0 at the clamp to ``carry`` at the top). With ``chord_path`` (the default)
    the steps after one that ends an intermediate sub-step are taken at the next sub-steps' gripper poses, so
    one factorisation serves up to 1 + ``chord`` sub-steps; without it, all 1 + ``chord`` steps are taken at
    the same pose and judged together. The final equilibrium is converged to ``xtol`` and ``ftol``.
    :data:`CONVERGED_PATH` converges every intermediate equilibrium instead (the same final accuracy at about
    twice the Newton iterations: the reference path the defaults are checked against).
    """
    path = _plan(model, state, pos, quat)
    body = _newton_body(model, path)
    loop = jax.lax.while_loop(lambda lp: _active(path, lp), body, _start(model, state, path))
    return _finish(model, state, path, loop)


@struct.dataclass
class _Path:
    """One control step's joint-space path (per environment): IK result, joint ends, sub-step count."""

    ik: robot.IKResult
    q0: jax.Array
    q1: jax.Array
    n: jax.Array
    budget: jax.Array


def _plan(model: SceneModel, state: SimState, pos, quat) -> _Path:
    opts = model.opt
    pos = jnp.asarray(pos, jnp.float64)
    quat = jnp.asarray(quat, jnp.float64)
    res = robot.ik(model.arm, state.q, pos, quat)
    n = joint_path_substeps(model, state.q, res.q, opts.max_substep, opts.max_subrot, opts.max_substeps)
    n = jnp.where(res.ok, n, 0)
    return _Path(ik=res, q0=state.q, q1=res.q, n=n, budget=opts.max_iter * n)


def _pose_at(model, path: _Path, k):
    return robot.tcp_pose(model.arm, path.q0 + k / jnp.maximum(path.n, 1) * (path.q1 - path.q0))


class _Loop(NamedTuple):
    """The state of the flat Newton loop over a control step's sub-steps (per environment).

    Attributes:
      k: () int32 the sub-step being solved (1 .. path.n; past n when the path is done).
      x: (nvert, 3) the current iterate, m.  x_prev: (nvert, 3) the last sub-step's equilibrium, m.
      iterations: () int32 Newton iterations so far.  shift: () the Hessian's current diagonal shift.
      failed: () bool, the last factorisation's step failed (for the shift schedule).
    """

    k: jax.Array
    x: jax.Array
    x_prev: jax.Array
    iterations: jax.Array
    shift: jax.Array
    failed: jax.Array


def _start(model: SceneModel, state: SimState, path: _Path) -> _Loop:
    """The loop's first state: the bar carried along with the gripper's first sub-step, weighted from 0 at
    the clamp to ``model.opt.carry`` at the top (a predictor for the first equilibrium; the held layer is set to
    the gripper's pose by the Newton iteration itself)."""
    fm = model.flex
    weight = jnp.repeat(jnp.linspace(0.0, model.opt.carry, fm.n_layers), fm.n_per)[:, None]
    a, b = _pose_at(model, path, 0), _pose_at(model, path, 1)
    moved = b[0] + (state.x - a[0]) @ (b[1] @ a[1].T).T
    x_start = state.x + weight * (moved - state.x)
    return _Loop(jnp.int32(1), x_start, state.x, jnp.int32(0), jnp.zeros((), jnp.float64), jnp.zeros((), bool))


def _active(path: _Path, lp: _Loop) -> jax.Array:
    """() bool: the environment's path is not finished and its iteration budget not spent."""
    return (lp.k <= path.n) & (lp.iterations < path.budget)


def _newton_body(model: SceneModel, path: _Path):
    """One Newton iteration of the flat loop over the path's sub-steps (:class:`_Loop` -> :class:`_Loop`).

    One factorisation of the Hessian, then 1 + ``opts.chord`` steps with it (:func:`mjx_dlo.flex.newton_step`).
    With ``opts.chord_path`` each step is judged on its own, and a step that ends an intermediate sub-step is
    followed by the next one at the next sub-step's gripper pose, from the predicted state: one
    factorisation then serves up to 1 + ``chord`` sub-steps."""
    fm, opts = model.flex, model.opt

    def held_at(k):
        p, r = _pose_at(model, path, k)
        return scene.held_positions(model, p, r)

    def judge(k, x, x_prev, x_new, step, force):
        """Advance the sub-step after a step to ``x_new``: (k, x, x_prev)."""
        final = k == path.n
        # The final equilibrium also needs a small net force where the last step started (the force after
        # it is smaller still): in the bar's stiff directions a step under xtol can leave a force of 1e-6 N.
        conv = jnp.where(final, (step <= opts.xtol) & (force <= opts.ftol), step <= opts.xtol_path)
        advance = conv & ~final
        return (jnp.where(conv, k + 1, k), jnp.where(advance, 2.0 * x_new - x_prev, x_new),
                jnp.where(advance, x_new, x_prev))

    def body(lp: _Loop) -> _Loop:
        k, x, x_prev, it, shift, failed_before = lp
        if not opts.chord_path:
            x_new, step, force, failed = flex.newton_step(fm, x, held_at(k), shift, opts.chord)
            k, x, x_prev = judge(k, x, x_prev, x_new, step, force)
        else:
            # The gripper's poses at the sub-steps this iteration can reach, in one batched evaluation of the
            # arm's kinematics (three separate ones cost about 9% of an iteration).
            k0 = k
            helds = jax.vmap(held_at)(jnp.minimum(k0 + jnp.arange(1 + opts.chord), path.n))
            x = x.at[fm.held].set(helds[0])
            factor = flex.newton_factor(fm, x, shift)
            for j in range(1 + opts.chord):
                if j > 0:  # the sub-step may have advanced (or the path ended: then nothing changes)
                    x = x.at[fm.held].set(helds[jnp.minimum(k, path.n) - k0])
                x_new, step, force, failed_j = flex.newton_move(fm, factor, x, shift)
                if j == 0:  # the factorisation's own step: what the shift schedule goes by
                    failed = failed_j
                on = k <= path.n
                moved = judge(k, x, x_prev, x_new, step, force)
                k, x, x_prev = jax.tree.map(lambda a, b, on=on: jnp.where(on, a, b), moved, (k, x, x_prev))
        return _Loop(k, x, x_prev, it + 1, flex.next_shift(shift, failed, failed_before), failed)

    return body


def _finish(model: SceneModel, state: SimState, path: _Path, lp: _Loop) -> SimState:
    fm = model.flex
    res = path.ik
    x, iters = lp.x, lp.iterations
    conv = lp.k > path.n
    finite = jnp.all(jnp.isfinite(x))
    inside = jnp.max(jnp.abs(x - fm.x0)) < 5.0
    diverged = res.ok & ~(finite & inside)
    applied = res.ok & ~diverged & conv
    reason = jnp.where(res.ok, jnp.where(applied, 0, len(robot.REASONS)), res.reason).astype(jnp.int32)
    p1, r1 = robot.tcp_pose(model.arm, path.q1)
    keep = lambda new, old: jnp.where(applied, new, old)  # noqa: E731
    return SimState(
        x=keep(x, state.x),
        v=jnp.zeros_like(state.v),
        q=keep(path.q1, state.q),
        tcp_pos=keep(p1, state.tcp_pos),
        tcp_quat=keep(mat_to_quat(r1), state.tcp_quat),
        rejected=~applied,
        reason=reason,
        diverged=diverged,
        iterations=iters,
        residual=keep(flex.residual_force(fm, x), state.residual),
    )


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
    Follows ``model.opt`` as :func:`move_tcp` does.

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
    path = jax.vmap(lambda s, p, q: _plan(model, s, p, q))(states, pos, quat)
    loops = jax.vmap(lambda s, pa: _start(model, s, pa))(states, path)
    sizes = chunk_sizes(chunk, n_env)

    def masked(pa, lp):
        new, on = _newton_body(model, pa)(lp), _active(pa, lp)
        return jax.tree.map(lambda a, b: jnp.where(on, a, b), new, lp)

    def round_(size, rnd):
        loops, on = rnd  # on: (n_env,) bool, the environments still iterating
        idx = jnp.argsort(~on, stable=True)[:size].astype(jnp.int32)  # the active environments first
        sub_path, sub = jax.tree.map(lambda a: a[idx], (path, loops))
        sub = jax.lax.fori_loop(0, inner, lambda _, lp: jax.vmap(masked)(sub_path, lp), sub)
        loops = jax.tree.map(lambda a, b: a.at[idx].set(b), loops, sub)
        return loops, on.at[idx].set(jax.vmap(_active)(sub_path, sub))

    # Rounds of the largest chunk while the environments still iterating fill it, then of the next smaller
    # one, down to the smallest, which runs until none is left (the active count only falls).
    rnd = (loops, jax.vmap(_active)(path, loops))
    for size in reversed(sizes):
        least = size if size != sizes[0] else 1
        rnd = jax.lax.while_loop(lambda r, m=least: jnp.sum(r[1]) >= m, functools.partial(round_, size), rnd)
    return jax.vmap(lambda s, pa, lp: _finish(model, s, pa, lp))(states, path, rnd[0])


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


def step(model: SceneModel, state: SimState, q_next: jax.Array) -> SimState:
    """One dynamic step (MuJoCo's ``discrete`` integrator, h = the model's timestep) with the arm moving
    to joint angles ``q_next`` (7,) rad during the step. For dynamics; the control step is quasi-static."""
    p, r = robot.tcp_pose(model.arm, q_next)
    x, v = flex.step(model.flex, state.x, state.v, scene.held_positions(model, p, r))
    return state.replace(x=x, v=v, q=q_next, tcp_pos=p, tcp_quat=mat_to_quat(r))


__all__ = [
    "REASONS",
    "CONVERGED_PATH",
    "Options",
    "SimState",
    "load",
    "init",
    "features",
    "settle",
    "move_tcp",
    "move_tcp_batch",
    "step",
    "check_command",
    "MujocoBackend",
]
