"""The simulator API (mjx_dlo.sim): quasi-static control steps against MuJoCo's C engine (MujocoBackend),
equilibria checked in MuJoCo's own forces, batching, rejection of bad commands, and scene variants."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mjx_dlo import sim
from mjx_dlo.sim import mujoco as mujoco_backend
from mjx_dlo.sim import robot, scene
from mjx_dlo.sim.transforms import mat_to_quat, rot_x, rot_y

N_POSES = 20
BOX_LOW = np.array([0.404, -0.25, 0.271])
BOX_HIGH = np.array([0.604, 0.25, 0.521])
TILT = 0.5
MAX_COMMAND = 0.045  # longest TCP move of one control step, m (the paper's control steps)
FEATURE_TOL = 1e-3  # JAX vs MuJoCo feature points, m (issue requirement)
MJ_SETTLE_TOL = 1e-6  # MuJoCo reference: settle until the fastest vertex is slower than this, m/s


def down_quat(a: float = 0.0, b: float = 0.0) -> np.ndarray:
    """TCP pointing down, tilted by a about x and b about y (rad), wxyz."""
    return np.asarray(mat_to_quat(rot_x(jnp.pi) @ rot_x(a) @ rot_y(b)))


def batch(tree, n: int):
    return jax.tree.map(lambda a: jnp.broadcast_to(a, (n, *a.shape)), tree)


def select(mask, new, old):
    """Per-environment where(mask, new, old) over a batched state."""
    return jax.tree.map(lambda a, b: jnp.where(mask.reshape(-1, *([1] * (a.ndim - 1))), a, b), new, old)


@pytest.fixture(scope="module")
def move(model):
    """jit(sim.move_tcp) for one environment."""
    return jax.jit(lambda s, p, q: sim.move_tcp(model, s, p, q))


@pytest.fixture(scope="module")
def move_batch(model):
    """jit(vmap(sim.move_tcp)) (recompiled per batch size)."""
    return jax.jit(jax.vmap(lambda s, p, q: sim.move_tcp(model, s, p, q)))


# --------------------------------------------------------------------------- statics vs MuJoCo


def sample_poses(model, rng: np.random.Generator, n: int):
    """n random TCP poses in the box that the IK reaches from home, with their tilt angles."""
    pos = rng.uniform(BOX_LOW, BOX_HIGH, (3 * n, 3))
    ab = rng.uniform(-TILT, TILT, (3 * n, 2))
    quat = np.stack([down_quat(a, b) for a, b in ab])
    ik = jax.jit(jax.vmap(lambda p, q: robot.ik(model.arm, model.home_q, p, q)))
    ok = np.asarray(ik(jnp.asarray(pos), jnp.asarray(quat)).ok)
    keep = np.flatnonzero(ok)[:n]
    assert len(keep) == n, f"only {ok.sum()} of {3 * n} sampled poses are reachable"
    return pos[keep], ab[keep]


def command_paths(model, pos, ab):
    """Per pose: the straight path from the home TCP pose, in commands of at most MAX_COMMAND metres
    (tilt angles interpolated alike). Returns pos (n, k, 3), quat (n, k, 4), count (n,)."""
    p_home = np.asarray(robot.tcp_pose(model.arm, model.home_q)[0])
    counts = np.maximum(1, np.ceil(np.linalg.norm(pos - p_home, axis=1) / MAX_COMMAND - 1e-9)).astype(int)
    k_max = counts.max()
    cmd_pos = np.zeros((len(pos), k_max, 3))
    cmd_quat = np.zeros((len(pos), k_max, 4))
    for i, (p, (a, b), n) in enumerate(zip(pos, ab, counts, strict=True)):
        for k in range(k_max):
            s = min(k + 1, n) / n
            cmd_pos[i, k] = p_home + s * (p - p_home)
            cmd_quat[i, k] = down_quat(s * a, s * b)
    steps = np.linalg.norm(np.diff(np.concatenate([np.broadcast_to(p_home, (len(pos), 1, 3)), cmd_pos], 1), axis=1),
                           axis=-1)
    assert steps.max() <= MAX_COMMAND + 1e-12
    return cmd_pos, cmd_quat, counts


#: The option sets of sim.move_tcp that the statics are checked with: the defaults and sim.CONVERGED_PATH.
SETTLES = {"default": sim.Options(), "converged": sim.CONVERGED_PATH}


@pytest.fixture(scope="module")
def statics(model, move_batch):
    """N_POSES random poses reached by a few control steps, in JAX (batched; with the default options and with
    sim.CONVERGED_PATH) and in MuJoCo (strict settle)."""
    rng = np.random.default_rng(2024)
    pos, ab = sample_poses(model, rng, N_POSES)
    cmd_pos, cmd_quat, counts = command_paths(model, pos, ab)

    converged = model.replace(opt=SETTLES["converged"])
    moves = {"default": move_batch, "converged": jax.jit(jax.vmap(lambda s, p, q: sim.move_tcp(converged, s, p, q)))}
    states = {name: batch(sim.init(model), N_POSES) for name in moves}
    ref = sim.MujocoBackend(model, settle_tol=MJ_SETTLE_TOL)
    mj = [ref.init() for _ in range(N_POSES)]
    jax_rejected, mj_log = {name: [] for name in moves}, []
    iterations = dict.fromkeys(moves, 0)  # Newton iterations over all control steps
    for k in range(cmd_pos.shape[1]):
        active = counts > k
        for name, move in moves.items():
            new = move(states[name], jnp.asarray(cmd_pos[:, k]), jnp.asarray(cmd_quat[:, k]))
            for i in np.flatnonzero(active & np.asarray(new.rejected)):
                jax_rejected[name].append((int(i), k, sim.REASONS[int(new.reason[i])]))
            states[name] = select(jnp.asarray(active), new, states[name])
            iterations[name] += int(np.sum(np.asarray(new.iterations)[active]))
        idx = np.flatnonzero(active)
        out = ref.move_tcp_batch([mj[i] for i in idx], cmd_pos[idx, k], cmd_quat[idx, k])
        for i, st in zip(idx, out, strict=True):
            mj[i] = st
            mj_log.append((int(i), k, st.rejected, st.settled, st.warnings, st.steps))
    return {"states": states, "mj": mj, "ref": ref, "pos": pos, "ab": ab, "counts": counts,
            "jax_rejected": jax_rejected, "mj_log": mj_log, "iterations": iterations}


@pytest.mark.parametrize("settle", SETTLES)
def test_statics_match_mujoco(model, statics, settle):
    """Issue requirement: feature points of JAX and MuJoCo within 1 mm at >= 20 random reachable poses."""
    assert statics["counts"].max() >= 5  # paths of several control steps
    assert statics["jax_rejected"][settle] == []
    bad = [e for e in statics["mj_log"] if e[2] or not e[3] or e[4]]
    assert bad == [], f"MuJoCo (env, command, rejected, settled, warnings, steps): {bad}"
    states, ref = statics["states"][settle], statics["ref"]
    assert not np.any(np.asarray(states.rejected)) and not np.any(np.asarray(states.diverged))
    feats = np.asarray(jax.vmap(lambda x: scene.feature_points(model, x))(states.x))
    diffs = []
    for i, st in enumerate(statics["mj"]):
        np.testing.assert_allclose(ref.arm_q(st), np.asarray(states.q[i]), atol=1e-9)  # same joint path
        diffs.append(np.max(np.linalg.norm(ref.features(st) - feats[i], axis=-1)))
    diffs = np.asarray(diffs)
    # The TCP reached the sampled poses (IK tolerance 1 cm), and the bar really deformed.
    assert np.max(np.linalg.norm(np.asarray(states.tcp_pos) - statics["pos"], axis=-1)) < 0.01
    rest = np.asarray(scene.feature_points(model, model.flex.x0))
    assert np.max(np.linalg.norm(feats - rest, axis=-1)) > 0.1
    assert diffs.max() <= FEATURE_TOL, f"feature distance JAX vs MuJoCo per pose (m): {np.round(diffs, 7)}"


def test_default_path_takes_fewer_iterations(statics):
    """The default path (one step per intermediate sub-step, a factorisation serving up to three of them)
    reaches the same equilibria as sim.CONVERGED_PATH (above) in fewer Newton iterations."""
    it = statics["iterations"]
    assert it["default"] < 0.8 * it["converged"], it


def test_chord_path_with_one_step_per_factorisation_is_the_plain_path(model):
    """With one step per factorisation (chord=0) there are no chord steps to take along the path, so
    ``chord_path`` (each step judged on its own, later steps at later poses) must give the plain loop (all steps
    of an iteration at one pose, judged together): the same iteration counts, and the same states to round-off
    (``chord_path`` evaluates an iteration's gripper poses in one batched call of the arm's kinematics, which
    can differ from separate calls in the last bit)."""
    rng = np.random.default_rng(5)
    s0 = sim.init(model)
    n = 8
    pos = np.asarray(s0.tcp_pos) + rng.uniform(-MAX_COMMAND, MAX_COMMAND, (n, 3)) / np.sqrt(3)
    quat = np.stack([down_quat(a, b) for a, b in rng.uniform(-0.2, 0.2, (n, 2))])
    out = {}
    for chord_path in (True, False):
        m = model.replace(opt=model.opt.replace(chord=0, chord_path=chord_path))
        move = jax.jit(jax.vmap(lambda s, p, q, m=m: sim.move_tcp(m, s, p, q)))
        out[chord_path] = move(batch(s0, n), jnp.asarray(pos), jnp.asarray(quat))
    assert not np.any(np.asarray(out[True].rejected))
    assert np.min(np.asarray(out[True].iterations)) >= 3  # several sub-steps each
    np.testing.assert_array_equal(np.asarray(out[True].iterations), np.asarray(out[False].iterations))
    np.testing.assert_allclose(np.asarray(out[True].x), np.asarray(out[False].x), rtol=0, atol=1e-12)


@pytest.mark.parametrize("settle", SETTLES)
def test_jax_equilibria_in_mujoco_forces(model, statics, settle):
    """The JAX settled states, set into MuJoCo at zero velocity: net force on every free vertex < 1e-6 N."""
    m = model.mj_model
    d = mujoco.MjData(m)
    dofs = mujoco_backend.vertex_dofs(model)
    free = dofs[dofs[:, 0] >= 0].reshape(-1)
    states = statics["states"][settle]
    rng = np.random.default_rng(11)
    net_max = np.zeros(N_POSES)
    for i in range(N_POSES):
        x, q = np.asarray(states.x[i]), np.asarray(states.q[i])
        d.qpos[:], d.qvel[:] = mujoco_backend.to_mujoco(model, x, np.zeros_like(x), q)
        mujoco.mj_forward(m, d)
        np.testing.assert_allclose(mujoco_backend.vertex_positions(model, d), x, atol=1e-9)  # held layer too
        net_max[i] = np.max(np.abs((d.qfrc_passive - d.qfrc_bias)[free]))
        # The criterion is sharp: moving the free vertices by 1 micrometre gives net forces far above it.
        d.qpos[free] += rng.normal(0.0, 1e-6, len(free))
        mujoco.mj_forward(m, d)
        assert np.max(np.abs((d.qfrc_passive - d.qfrc_bias)[free])) > 1e-3
    assert np.all(net_max < 1e-6), f"MuJoCo net force (N) at the JAX equilibria: {net_max}"
    # The residual the JAX solver reports is this same net force.
    np.testing.assert_allclose(np.asarray(states.residual), net_max, rtol=1e-3, atol=1e-10)


# --------------------------------------------------------------------------- batching


N_BATCH = 1024


@pytest.fixture(scope="module")
def batch_1024(model, move_batch):
    """One control step (a small random move from home) in each of 1024 environments, jit + vmap."""
    rng = np.random.default_rng(7)
    s0 = sim.init(model)
    pos = np.asarray(s0.tcp_pos) + rng.uniform(-0.02, 0.02, (N_BATCH, 3))
    quat = np.stack([down_quat(a, b) for a, b in rng.uniform(-0.1, 0.1, (N_BATCH, 2))])
    out = move_batch(batch(s0, N_BATCH), jnp.asarray(pos), jnp.asarray(quat))
    return s0, pos, quat, jax.block_until_ready(out)


def test_vmap_1024_environments(model, move, batch_1024):
    """Issue requirement: jax.vmap + jax.jit of sim.move_tcp over 1024 environments."""
    s0, pos, quat, out = batch_1024
    n, nvert = N_BATCH, model.flex.x0.shape[0]
    assert out.x.shape == (n, nvert, 3) and out.v.shape == (n, nvert, 3) and out.q.shape == (n, 7)
    assert out.tcp_pos.shape == (n, 3) and out.tcp_quat.shape == (n, 4)
    assert out.rejected.shape == out.reason.shape == out.residual.shape == out.iterations.shape == (n,)
    for leaf in jax.tree.leaves(out):
        assert np.all(np.isfinite(np.asarray(leaf, dtype=float)))
    assert np.asarray(out.rejected).sum() <= n // 100, np.unique(np.asarray(out.reason), return_counts=True)
    assert not np.any(np.asarray(out.diverged))
    ok = ~np.asarray(out.rejected)
    assert np.max(np.asarray(out.residual)[ok]) < 1e-4  # settled (the tight bound: test below)
    assert np.max(np.linalg.norm(np.asarray(out.tcp_pos)[ok] - pos[ok], axis=-1)) < 0.01
    feats = jax.vmap(lambda x: scene.feature_points(model, x))(out.x)
    assert feats.shape == (n, 4, 3)
    assert np.min(np.max(np.abs(np.asarray(out.x) - np.asarray(s0.x)), axis=(1, 2))) > 1e-3  # all moved
    # Batched and single-environment control steps agree.
    for i in (0, 517, n - 1):
        single = move(s0, jnp.asarray(pos[i]), jnp.asarray(quat[i]))
        np.testing.assert_allclose(np.asarray(out.x[i]), np.asarray(single.x), atol=1e-7)
        np.testing.assert_allclose(np.asarray(out.q[i]), np.asarray(single.q), atol=1e-9)


def test_move_tcp_batch_equals_vmap(model, batch_1024):
    """move_tcp_batch packs the settling environments into chunks (smaller ones as the batch drains): each
    one still takes exactly its own Newton iterations, so the result equals jax.vmap(move_tcp), iteration
    counts included."""
    s0, pos, quat, out = batch_1024
    n = 256
    assert sim.chunk_sizes(32, n) == (4, 8, 16, 32)  # the batch drains through all four sizes
    packed = jax.jit(lambda s, p, q: sim.move_tcp_batch(model, s, p, q, chunk=32))(
        batch(s0, n), jnp.asarray(pos[:n]), jnp.asarray(quat[:n]))
    np.testing.assert_array_equal(np.asarray(packed.iterations), np.asarray(out.iterations[:n]))
    assert len(np.unique(np.asarray(packed.iterations))) > 2  # the batch's members did take different counts
    np.testing.assert_allclose(np.asarray(packed.x), np.asarray(out.x[:n]), atol=1e-12)
    np.testing.assert_array_equal(np.asarray(packed.rejected), np.asarray(out.rejected[:n]))


def test_mesh_chunk_is_capped_on_several_host_devices():
    """Chunks above sim.MAX_MESH_CHUNK have hung XLA's CPU runtime on 2 host devices: they are capped there,
    with a warning, and left alone on one device or on accelerators."""
    from types import SimpleNamespace

    cpu, gpu = SimpleNamespace(platform="cpu"), SimpleNamespace(platform="gpu")
    mesh = lambda *devs: SimpleNamespace(devices=np.array(devs), size=len(devs))  # noqa: E731
    with pytest.warns(UserWarning, match="capped"):
        assert sim.mesh_chunk(128, mesh(cpu, cpu)) == sim.MAX_MESH_CHUNK
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert sim.mesh_chunk(64, mesh(cpu, cpu)) == 64
        assert sim.mesh_chunk(128, mesh(cpu)) == 128
        assert sim.mesh_chunk(128, mesh(gpu, gpu)) == 128


def test_vmap_1024_equilibria_are_tight(batch_1024):
    """Every accepted control step ends in static equilibrium: net force below 1e-6 N on every vertex."""
    out = batch_1024[3]
    res = np.asarray(out.residual)[~np.asarray(out.rejected)]
    bad = np.sort(res[res >= 1e-6])[::-1]
    assert len(bad) == 0, (f"{len(bad)} of {len(res)} environments settled with a net force >= 1e-6 N "
                           f"(largest {bad[:5]} N)")


# --------------------------------------------------------------------------- rejection and bad input


def assert_unchanged(before, after):
    for name in ("x", "q", "tcp_pos", "tcp_quat", "residual"):
        np.testing.assert_array_equal(np.asarray(getattr(after, name)), np.asarray(getattr(before, name)), name)
    np.testing.assert_array_equal(np.asarray(after.v), 0.0)


def test_rejected_commands_keep_the_state(model, move):
    s0 = sim.init(model)
    start = move(s0, jnp.asarray(np.asarray(s0.tcp_pos) + [0.0, 0.03, -0.02]), jnp.asarray(down_quat(0.1)))
    assert not bool(start.rejected)

    far = move(start, jnp.array([2.0, 0.0, 0.5]), jnp.asarray(down_quat()))
    assert bool(far.rejected) and not bool(far.diverged)
    assert sim.REASONS[int(far.reason)] == "position error"
    assert_unchanged(start, far)

    nan = move(start, jnp.array([np.nan, 0.0, 0.4]), jnp.asarray(down_quat()))
    assert bool(nan.rejected) and sim.REASONS[int(nan.reason)] == "non-finite"
    for leaf in jax.tree.leaves(nan):
        assert np.all(np.isfinite(np.asarray(leaf, dtype=float)))
    assert_unchanged(start, nan)

    # The applied command after a rejected one behaves as if the rejected one had not been sent.
    target = jnp.asarray(np.asarray(s0.tcp_pos) + [0.02, 0.0, -0.03])
    a = move(nan, target, jnp.asarray(down_quat()))
    b = move(start, target, jnp.asarray(down_quat()))
    assert not bool(a.rejected)
    np.testing.assert_array_equal(np.asarray(a.x), np.asarray(b.x))


def test_mujoco_backend_rejects(model):
    ref = sim.MujocoBackend(model)
    st = ref.init()
    out = ref.move_tcp(st, [2.0, 0.0, 0.5], down_quat())
    assert out.rejected and sim.REASONS[out.reason] == "position error"
    np.testing.assert_array_equal(out.qpos, st.qpos)
    with pytest.raises(ValueError, match="NaN"):
        ref.move_tcp(st, [np.nan, 0.0, 0.4], down_quat())
    with pytest.raises(ValueError):
        ref.move_tcp(st, [0.5, 0.0, 0.4], [1.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="unknown MuJoCo solver 'pgs'"):
        sim.MujocoBackend(model, solver="pgs")


def test_mujoco_settle_reports_warnings(model):
    """A settle MuJoCo warns about (a NaN velocity, which makes it reset the data) says so in ``MjState.warnings``;
    a clean one reports none."""
    ref = sim.MujocoBackend(model, max_settle_steps=1)
    st = ref.init()
    assert ref.settle(dataclasses.replace(st, qvel=st.qvel + 1e-3)).warnings == 0
    bad = st.qvel.copy()
    bad[ref.vertex_dofs[0]] = np.nan
    assert ref.settle(dataclasses.replace(st, qvel=bad)).warnings == 1


def test_mujoco_backend_joint_path_and_speed(model):
    """The backend's public pieces of a control step (used by benchmarks/warp.py): the IK and sub-step count
    of a command, and the fastest vertex speed of a batch of velocities."""
    ref = sim.MujocoBackend(model)
    st = ref.init()
    res, n = ref.joint_path(ref.arm_q(st), [2.0, 0.0, 0.5], down_quat())
    assert not bool(res.ok) and n == 0
    target = np.asarray(sim.init(model).tcp_pos) + [0.0, 0.04, -0.03]  # 5 cm: 4 sub-steps of <= 1.5 cm
    res, n = ref.joint_path(ref.arm_q(st), target, down_quat())
    assert bool(res.ok) and n == 4
    np.testing.assert_allclose(np.asarray(robot.tcp_pose(model.arm, res.q)[0]), target, atol=1e-3)
    qvel = np.zeros((2, ref.m.nv))
    qvel[1, ref.vertex_dofs[6:8]] = [3.0, 4.0]  # one vertex (3 dofs each) moving at 5 m/s
    qvel[:, ref.arm_dofs] = 100.0  # the arm's speed does not count
    np.testing.assert_allclose(ref.max_speed(qvel), [0.0, 5.0])
    assert ref.max_speed(qvel[1]).shape == ()


def test_mujoco_step_states_is_its_move_tcp(model):
    """MujocoBackend.step_states (JAX SimStates in and out, through a callback inside jit: what an environment
    ``env.on(backend)`` steps) takes the same control step as the backend's numpy move_tcp, twice in a row from the
    same start; an unreachable command keeps the state, with the IK's reason."""
    ref = sim.MujocoBackend(model, timestep=0.5)
    step = jax.jit(ref.step_states)
    targets = [np.array([0.52, 0.05, 0.48]), np.array([0.5, 0.08, 0.45])]
    quats = [down_quat(0.1, -0.1), down_quat(-0.05, 0.0)]
    states, mj = batch(sim.init(model), 2), ref.init()
    for target, quat in zip(targets, quats, strict=True):
        pos = jnp.asarray(np.stack([target, [2.0, 0.0, 0.5]]))
        before = states
        states = step(states, pos, jnp.asarray(np.stack([quat, quat])))
        mj = ref.move_tcp(mj, target, quat)
        assert not bool(states.rejected[0]) and not bool(states.diverged[0]) and int(states.iterations[0]) == mj.steps
        np.testing.assert_allclose(np.asarray(states.x[0]), ref.positions(mj), rtol=0, atol=1e-9)
        np.testing.assert_allclose(np.asarray(states.q[0]), ref.arm_q(mj), rtol=0, atol=1e-12)
        assert bool(states.rejected[1]) and sim.REASONS[int(states.reason[1])] == "position error"
        np.testing.assert_array_equal(np.asarray(states.x[1]), np.asarray(before.x[1]))
    np.testing.assert_allclose(np.asarray(sim.features(model, jax.tree.map(lambda a: a[0], states))),
                               ref.features(mj), rtol=0, atol=1e-9)


def test_bad_input():
    with pytest.raises(FileNotFoundError):
        sim.load(scene_path="/nonexistent.xml")
    with pytest.raises(ValueError, match="length"):
        sim.load(length=-1)
    good_pos, good_quat = [0.5, 0.0, 0.4], [0.0, 1.0, 0.0, 0.0]
    pos, quat = sim.check_command(good_pos, good_quat)
    assert pos.shape == (3,) and quat.shape == (4,) and pos.dtype == np.float64
    with pytest.raises(ValueError):
        sim.check_command([np.nan, 0.0, 0.4], good_quat)
    with pytest.raises(ValueError):
        sim.check_command(good_pos, [np.nan, 1.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="position"):
        sim.check_command([0.5, 0.0], good_quat)
    with pytest.raises(ValueError, match="quaternion"):
        sim.check_command(good_pos, [0.0, 1.0, 0.0])
    with pytest.raises(ValueError):
        sim.check_command(np.zeros((2, 3)), np.ones((2, 4)), batch_shape=(3,))


def test_options_live_on_the_model(model):
    """sim.Options: validated, compared and hashed by value, a static part of the model's pytree (so a jitted
    program tells two options apart and shares one program between equal ones), recorded as a JSON-able dict."""
    assert model.opt == sim.Options() and hash(sim.Options(max_substep=1)) == hash(sim.Options(max_substep=1.0))
    structure = jax.tree_util.tree_structure
    assert structure(model.replace(opt=sim.Options(chord=2))) == structure(model)
    assert structure(model.replace(opt=sim.CONVERGED_PATH)) != structure(model)
    assert sim.Options.from_dict(json.loads(json.dumps(sim.CONVERGED_PATH.asdict()))) == sim.CONVERGED_PATH
    assert sim.Options.from_dict({"chord": 1}) == sim.Options(chord=1)
    for bad in ({"chord": 1.5}, {"max_substep": 0.0}, {"xtol": float("nan")}, {"carry": 2.0},
                {"chord_path": 1}, {"max_iter": 0}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            sim.Options(**bad)
    with pytest.raises(TypeError, match="no field chrd"):
        sim.Options().replace(chrd=1)
    with pytest.raises(TypeError, match="sim.Options"):
        sim.load(opt={"chord": 1})


def test_move_tcp_batch_rejects_a_nonpositive_max_batch(model):
    states = batch(sim.init(model), 2)
    pos, quat = jnp.broadcast_to(states.tcp_pos[0], (2, 3)), jnp.broadcast_to(states.tcp_quat[0], (2, 4))
    with pytest.raises(ValueError, match="max_batch"):
        sim.move_tcp_batch(model, states, pos, quat, max_batch=0)


# --------------------------------------------------------------------------- variants


VARIANTS = [{"length": 0.8}, {"length": 1.2}, {"young": 0.05e6}]


@pytest.fixture(scope="module")
def variants():
    return [sim.load(**kw) for kw in VARIANTS]


def test_variants_rest_geometry(model, variants):
    fractions = np.array([0.25, 0.5, 0.75, 0.9375])
    for kw, vm in zip(VARIANTS, variants, strict=True):
        length = kw.get("length", 1.03)
        x0 = np.asarray(vm.flex.x0)
        top = x0[vm.flex.held, 2].mean()
        clamp = x0[: vm.flex.n_per, 2].mean()
        np.testing.assert_allclose(top - clamp, length, atol=1e-9)
        # The top stays where the gripper holds it: 2.4 cm above the home TCP.
        np.testing.assert_allclose(top - float(robot.tcp_pose(vm.arm, vm.home_q)[0][2]), 0.024, atol=1e-3)
        feats = np.asarray(scene.feature_points(vm, vm.flex.x0))
        expected = np.stack([np.full(4, scene.BAR_AXIS_XY[0] + vm.params.width / 2 + 0.007),
                             np.zeros(4), clamp + fractions * length], axis=-1)
        # 0.9375 = 15/16 (the paper's 0.9656 m of 1.03 m is 0.93748): 0.1 mm covers the rounding.
        np.testing.assert_allclose(feats, expected, atol=1e-4, err_msg=str(kw))
        assert vm.mj_model.nflex == 1 and vm.flex.n_layers == vm.params.layers
    # The material is read back from MuJoCo's compiled stiffness: linear in Young's modulus.
    soft = variants[2]
    np.testing.assert_allclose(np.asarray(soft.flex.stiffness), np.asarray(model.flex.stiffness) * 0.05e6 / 2.5e6,
                               rtol=1e-9, atol=1e-9 * np.abs(np.asarray(model.flex.stiffness)).max())


def test_variants_settle_after_sideways_move(variants):
    diffs = {}
    for kw, vm in zip(VARIANTS, variants, strict=True):
        s0 = sim.init(vm)
        target = np.asarray(s0.tcp_pos) + [0.0, 0.03, 0.0]
        move = jax.jit(lambda s, p, q, vm=vm: sim.move_tcp(vm, s, p, q))
        out = move(s0, jnp.asarray(target), jnp.asarray(down_quat()))
        assert not bool(out.rejected), (kw, sim.REASONS[int(out.reason)])
        for leaf in jax.tree.leaves(out):
            assert np.all(np.isfinite(np.asarray(leaf, dtype=float)))
        assert float(out.residual) < 1e-6, kw
        x = np.asarray(out.x)
        assert np.max(np.abs(x - np.asarray(vm.flex.x0))) > 0.005, kw  # it sagged and bent
        ref = sim.MujocoBackend(vm, settle_tol=MJ_SETTLE_TOL)
        st = ref.move_tcp(ref.init(), target, down_quat())
        assert not st.rejected and st.settled and st.warnings == 0, (kw, st.steps)
        diffs[str(kw)] = float(np.max(np.linalg.norm(ref.features(st) - np.asarray(sim.features(vm, out)), axis=-1)))
    assert all(v <= FEATURE_TOL for v in diffs.values()), diffs


#: The authors' scene variants (``sim.load(mesh=..., attachment=...)``).
AUTHORS = {"mesh": {"mesh": "authors"}, "both": {"mesh": "authors", "attachment": "authors"},
           "attachment": {"mesh": "3x17", "attachment": "authors"}}


@pytest.fixture(scope="module")
def authors():
    return {name: sim.load(**kw) for name, kw in AUTHORS.items()}


def test_authors_mesh_and_attachment(model, authors):
    """The authors' mesh (REFERENCE.md): 17 levels of 4 corners and a centre node on each end face, 104 tets,
    compiled by MuJoCo; their attachment: the top centre node and the two +x top corners (nearest the finger
    anchors) on the hand, the other two corners free."""
    fm = authors["mesh"].flex
    x0 = np.asarray(fm.x0)
    assert x0.shape == (70, 3) and fm.tets.shape == (104, 4) and authors["mesh"].mj_model.nflexelem == 104
    axis = np.asarray(scene.BAR_AXIS_XY)
    centre = np.flatnonzero(np.all(np.isclose(x0[:, :2], axis), axis=1))
    np.testing.assert_array_equal(centre, [68, 69])
    np.testing.assert_allclose(x0[69, 2] - x0[68, 2], 1.03, atol=1e-9)
    # Every tet has volume (none flat), all 70 nodes are used, and the bar's volume is its box's.
    t = np.asarray(fm.tets)
    vol = np.abs(np.einsum("ij,ij->i", np.cross(x0[t[:, 1]] - x0[t[:, 0]], x0[t[:, 2]] - x0[t[:, 0]]),
                           x0[t[:, 3]] - x0[t[:, 0]])) / 6
    assert vol.min() > 1e-6 and len(np.unique(t)) == 70
    np.testing.assert_allclose(vol.sum(), 0.05 * 0.05 * 1.03, rtol=1e-12)
    assert fm.pinned_ids == (0, 1, 2, 3, 68) and fm.held_ids == (64, 65, 66, 67, 69) and not fm.masked
    np.testing.assert_allclose(np.sum(np.asarray(fm.mass)), 0.2, rtol=1e-12)
    for name in ("both", "attachment"):
        vm = authors[name]
        held = np.asarray(vm.flex.x0)[list(vm.flex.held_ids)]
        assert vm.flex.masked and len(held) == 3
        np.testing.assert_allclose(np.sort(held[:, 0] - axis[0]), [0.0, 0.025, 0.025], atol=1e-9)
        np.testing.assert_allclose(np.sort(held[:, 1] - axis[1]), [-0.025, 0.0, 0.025], atol=1e-9)
        # MuJoCo's scene holds the same three on the hand and lets the other top corners move.
        moving = np.flatnonzero(mujoco_backend.vertex_dofs(vm)[:, 0] >= 0)
        fixed = [*vm.flex.pinned_ids, *vm.flex.held_ids]
        np.testing.assert_array_equal(moving, np.setdiff1d(np.arange(vm.flex.x0.shape[0]), fixed))
        assert len(moving) == vm.flex.n_per * (vm.params.layers - 1) - 3 + (1 if name == "both" else 0)
    hashes = {m.scene_hash for m in (model, *authors.values())}
    assert len(hashes) == 4  # goal sets and agents of one scene are not taken for another's
    with pytest.raises(ValueError, match="centre node"):
        sim.load(mesh="4x17", attachment="authors")
    with pytest.raises(ValueError, match="attachment"):
        sim.load(attachment="fingers")
    with pytest.raises(ValueError, match="section_nodes must be 2"):
        sim.load(section_nodes=3, end_centres=True)


@pytest.mark.parametrize("name", AUTHORS)
def test_authors_variants_match_mujoco(authors, name):
    """JAX and MuJoCo's C engine on the authors' variants: feature points within 1 mm (as the default's statics
    test) after a straight drop and moves with a tilt, from home."""
    vm = authors[name]
    ref = sim.MujocoBackend(vm, settle_tol=MJ_SETTLE_TOL)
    move = jax.jit(lambda s, p, q: sim.move_tcp(vm, s, p, q))
    s, r = sim.init(vm), ref.init()
    home = np.asarray(s.tcp_pos)
    diffs = []
    for dp, tilt in (([0, 0, -0.03], (0, 0)), ([0.03, 0.04, -0.01], (0.2, 0)), ([0.02, -0.02, -0.04], (0.1, -0.3))):
        s = move(s, jnp.asarray(home + dp), jnp.asarray(down_quat(*tilt)))
        r = ref.move_tcp(r, home + np.asarray(dp), down_quat(*tilt))
        assert not bool(s.rejected) and float(s.residual) < 1e-6
        assert not r.rejected and r.settled and r.warnings == 0, r.steps
        diffs.append(float(np.max(np.linalg.norm(ref.features(r) - np.asarray(sim.features(vm, s)), axis=-1))))
    assert max(diffs) <= FEATURE_TOL, diffs


def test_authors_attachment_bows_toward_minus_x(model, authors):
    """REFERENCE.md: held by the top centre node and the two +x corners, the bar bows toward -x under a straight
    3 cm drop of the TCP (their PyBullet bar by 4.8 cm); held by its whole top layer it stays straight."""
    bows = {}
    for name, vm in (("paper", model), *authors.items()):
        s = sim.init(vm)
        home, quat = np.asarray(s.tcp_pos), np.asarray(s.tcp_quat)
        for drop in (0.01, 0.02, 0.03):
            s = sim.move_tcp(vm, s, home - np.array([0.0, 0.0, drop]), quat)
            assert not bool(s.rejected)
        rest = np.asarray(sim.features(vm, sim.init(vm)))
        bows[name] = np.asarray(sim.features(vm, s))[:, :2] - rest[:, :2]
    for name in ("both", "attachment"):
        assert bows[name][:, 0].min() < -0.01, (name, bows[name])  # centimetres toward -x
        assert np.all(np.abs(bows[name][:, 1]) < np.abs(bows[name][:, 0]).max()), (name, bows[name])
    for name in ("paper", "mesh"):
        assert np.abs(bows[name]).max() < 0.002, (name, bows[name])


def test_scene_hash_ignores_cameras_only():
    """Goal sets and checkpoints carry the scene hash: moving a camera keeps it, a physics change does not."""
    xml = scene.scene_xml(scene.SceneParams().resolved())
    assert '<camera name="front"' in xml
    moved = xml.replace('<camera name="front" pos="', '<camera name="front" pos="1')
    assert moved != xml and scene.physics_hash(moved) == scene.physics_hash(xml)
    stiffer = scene.scene_xml(scene.SceneParams(young=3e6).resolved())
    assert scene.physics_hash(stiffer) != scene.physics_hash(xml)
    assert sim.load().scene_hash == scene.physics_hash(xml)


TWO_DEVICES = """
import dataclasses
import json
import jax, jax.numpy as jnp, numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec
from mjx_dlo import sim
model = sim.load()
rng = np.random.default_rng(3)
n = 16
s0 = jax.vmap(lambda _: sim.init(model))(jnp.arange(n))
pos = jnp.asarray(np.asarray(s0.tcp_pos) + rng.uniform(-0.04, 0.04, (n, 3)))
quat = jnp.broadcast_to(jnp.array([0.0, 1.0, 0.0, 0.0]), (n, 4))
mesh = Mesh(np.array(jax.devices()[:2]), ("env",))
one = jax.jit(lambda s, p, q: sim.move_tcp_batch(model, s, p, q, chunk=4))(s0, pos, quat)
put = lambda a: jax.device_put(a, NamedSharding(mesh, PartitionSpec("env")))
two = jax.jit(lambda s, p, q: sim.move_tcp_batch(model, s, p, q, chunk=4, mesh=mesh))(put(s0), put(pos), put(quat))
# 8 environments per device in slices of at most 3: 3 slices of 3, the last padded with a copy
three = jax.jit(lambda s, p, q: sim.move_tcp_batch(model, s, p, q, chunk=4, mesh=mesh, max_batch=3))(
    put(s0), put(pos), put(quat))
same = lambda a: bool(np.all(np.asarray(one.iterations) == np.asarray(a.iterations)))
diff = lambda a: float(np.max(np.abs(np.asarray(one.x) - np.asarray(a.x))))
print(json.dumps({"devices": len(two.x.sharding.device_set), "iters": np.asarray(one.iterations).tolist(),
                  "same_iters": same(two), "diff": diff(two), "sliced_same_iters": same(three),
                  "sliced_diff": diff(three),
                  "sliced_q": float(np.max(np.abs(np.asarray(one.q) - np.asarray(three.q))))}))
"""


def test_move_tcp_batch_over_two_devices(two_host_devices):
    """With a device mesh each device packs and settles its own share: the same result as one device, also
    when each share is settled in slices (``max_batch``, as on host devices past sim.MAX_MESH_BATCH)."""
    root = Path(__file__).resolve().parents[1]
    env = {**os.environ, "XLA_FLAGS": two_host_devices, "PYTHONPATH": str(root)}
    r = subprocess.run([sys.executable, "-c", TWO_DEVICES], cwd=root, env=env, capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["devices"] == 2 and out["same_iters"] and len(set(out["iters"])) > 1
    assert out["diff"] < 1e-12, out
    # settled in slices of at most max_batch environments per device: the same result again
    assert out["sliced_same_iters"] and out["sliced_diff"] < 1e-12 and out["sliced_q"] < 1e-12, out


def test_eager_calls_compile_once(model):
    """sim.move_tcp and sim.settle called eagerly in a Python loop (50 calls), as a notebook would, compile on the
    first call and reuse that program (the model is an argument of the jitted function): no new programs, no
    growth in the process's memory mappings (XLA maps each compiled program's kernels separately), and the same
    result as a jitted closure over the model."""

    def maps() -> int:
        with open("/proc/self/maps") as f:
            return sum(1 for _ in f)

    quat = jnp.array([0.0, 1.0, 0.0, 0.0])
    s = sim.move_tcp(model, sim.init(model), jnp.array([0.52, 0.05, 0.48]), quat)
    sim.settle(model, s).x.block_until_ready()
    programs, mapped = (sim.move_tcp._cache_size(), sim.settle._cache_size()), maps()
    for k in range(50):
        s = sim.move_tcp(model, s, jnp.array([0.52, 0.05 - 0.002 * k, 0.47]), quat)
        if k % 10 == 0:
            sim.settle(model, s).x.block_until_ready()
    assert (sim.move_tcp._cache_size(), sim.settle._cache_size()) == programs
    assert maps() - mapped < 100, maps() - mapped
    ref = jax.jit(lambda s, p, q: sim.move_tcp(model, s, p, q))(s, jnp.array([0.53, 0.0, 0.46]), quat)
    np.testing.assert_allclose(sim.move_tcp(model, s, jnp.array([0.53, 0.0, 0.46]), quat).x, ref.x, atol=1e-12)
    # the same scene loaded again is the same static model: its calls reuse the program too
    again = sim.load()
    np.testing.assert_allclose(sim.move_tcp(again, s, jnp.array([0.53, 0.0, 0.46]), quat).x, ref.x, atol=1e-12)
    assert sim.move_tcp._cache_size() == programs[0] and again.mj_model is not model.mj_model
    # the options are hashed by value: options equal to the model's reuse its program
    same = model.replace(opt=sim.Options(chord=2, carry=0.75))
    np.testing.assert_allclose(sim.move_tcp(same, s, jnp.array([0.53, 0.0, 0.46]), quat).x, ref.x, atol=1e-12)
    assert sim.move_tcp._cache_size() == programs[0]
