"""DDPG (mjx_dlo.ddpg) and the batched training program (mjx_dlo.ddpg.train) against closed forms and a known task."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

import mjx_dlo  # noqa: F401  (enables x64: everything below must stay float32 by itself)
from mjx_dlo import ddpg
from mjx_dlo.ddpg import checkpoint as ckpt
from mjx_dlo.ddpg import noise as ou
from mjx_dlo.ddpg import replay
from mjx_dlo.ddpg import train as T

sys.path.insert(0, str(Path(__file__).parent))
from pointmass import PointMass, success_rate  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
#: A small, fast DDPG for the point mass (the algorithm is the paper's; the networks are narrower).
PM = dict(mode="point_mass", num_envs=16, hidden=(64, 64), batch_size=64, updates_per_step=2, actor_lr=1e-3,
          log_every=10, checkpoint_every=0)


def quiet(*_):
    pass


# JAX's compile cache for every test here (tests/conftest.py).
pytestmark = pytest.mark.usefixtures("compile_cache")


def leaves_equal(a, b) -> bool:
    return all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b),
                                                                            strict=True))


def test_point_mass_reach_learns():
    env = PointMass()
    cfg = T.TrainConfig(**{**PM, "episodes": 100})
    state, summary = T.train(cfg, env, log=quiet)
    nets = ddpg.make_networks(env.observation_size, env.action_size, cfg.hidden)
    act = jax.jit(lambda o: nets.act(state.learner.actor, o))
    key = jax.random.PRNGKey(123)
    untrained = nets.init(jax.random.PRNGKey(5))[0]
    before = success_rate(env, lambda o: nets.act(untrained, o), key)
    after = success_rate(env, act, key)
    assert after >= 0.85 and before <= 0.3, (before, after)
    # the known solution: head straight for the goal (checked where the goal is far away)
    s = jax.vmap(env.reset)(jax.random.split(key, 256))
    far = np.asarray(jnp.linalg.norm(s.goal - s.pos, axis=-1) > 0.5)
    a, d = np.asarray(act(s.obs))[far], np.asarray(s.goal - s.pos)[far]
    cos = np.sum(a * d, -1) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(d, axis=-1))
    assert np.mean(cos) > 0.9, np.mean(cos)
    first = cfg.batch_size // cfg.num_envs  # updates start once batch_size transitions are stored (step 4)
    assert state.learner.updates == (cfg.episodes * env.episode_length - first + 1) * cfg.updates_per_step
    assert all(x.dtype == jnp.float32 for x in jax.tree.leaves(state.learner.actor))


def _batch(key, nets, w=1, b=32):
    ks = jax.random.split(key, 5)
    return {"obs": jax.random.normal(ks[0], (w, b, nets.obs_size), jnp.float32),
            "action": jax.random.uniform(ks[1], (w, b, nets.action_size), jnp.float32, -1, 1),
            "reward": jax.random.normal(ks[2], (w, b), jnp.float32),
            "next_obs": jax.random.normal(ks[3], (w, b, nets.obs_size), jnp.float32),
            "done": (jax.random.uniform(ks[4], (w, b)) < 0.3).astype(jnp.float32)}


def test_target_networks_track_with_tau():
    nets = ddpg.make_networks(5, 2, (16, 16))
    tau = 0.01
    # one Adam update: targets = tau * new online + (1 - tau) * old targets
    adam = optax.adam(1e-3)
    s0 = ddpg.init_learner(nets, jax.random.PRNGKey(0), adam, adam)
    s0 = s0.replace(target_actor=jax.tree.map(lambda p: p + 0.5, s0.actor))
    s1, _ = jax.jit(ddpg.make_update(nets, adam, adam, tau=tau))(s0, _batch(jax.random.PRNGKey(1), nets))
    for new, old, online in ((s1.target_actor, s0.target_actor, s1.actor), (s1.target_critic, s0.target_critic,
                                                                            s1.critic)):
        for n, o, p in zip(jax.tree.leaves(new), jax.tree.leaves(old), jax.tree.leaves(online), strict=True):
            np.testing.assert_allclose(n, tau * p + (1 - tau) * o, rtol=1e-6, atol=1e-7)
    assert not leaves_equal(s1.actor, s0.actor)
    # frozen online networks: the target's offset decays as (1 - tau)^k
    frozen = optax.sgd(0.0)
    s = ddpg.init_learner(nets, jax.random.PRNGKey(0), frozen, frozen)
    s = s.replace(target_critic=jax.tree.map(lambda p: p + 1.0, s.critic))
    update = jax.jit(ddpg.make_update(nets, frozen, frozen, tau=tau))
    k = 50
    for i in range(k):
        s, _ = update(s, _batch(jax.random.PRNGKey(i), nets))
    for t, p in zip(jax.tree.leaves(s.target_critic), jax.tree.leaves(s.critic), strict=True):
        np.testing.assert_allclose(t - p, (1 - tau) ** k, rtol=1e-4)


def test_worker_losses_sum_like_the_authors_allreduce():
    nets = ddpg.make_networks(5, 2, (16,))
    a, c = nets.init(jax.random.PRNGKey(0))
    batch = _batch(jax.random.PRNGKey(2), nets, w=4, b=8)
    c_sum, a_sum = ddpg.make_losses(nets, reduce="sum")
    c_mean, a_mean = ddpg.make_losses(nets, reduce="mean")
    per_worker = [c_mean(c, a, c, jax.tree.map(lambda x, i=i: x[i : i + 1], batch))[0] for i in range(4)]
    np.testing.assert_allclose(c_sum(c, a, c, batch)[0], np.sum(per_worker), rtol=1e-6)
    np.testing.assert_allclose(a_sum(a, c, batch), 4 * a_mean(a, c, batch), rtol=1e-6)
    # the critic's target: r + gamma (1 - done) Q'(s', mu'(s'))
    q_next = nets.q(c, batch["next_obs"], nets.act(a, batch["next_obs"]))
    y = batch["reward"] + 0.9 * (1 - batch["done"]) * q_next
    want = np.mean((nets.q(c, batch["obs"], batch["action"]) - y) ** 2)
    np.testing.assert_allclose(ddpg.make_losses(nets, gamma=0.9)[0](c, a, c, batch)[0], want, rtol=1e-6)


@pytest.mark.parametrize("dt", [1.0, 0.05])
def test_ou_noise_statistics(dt):
    p = ou.OUParams(theta=0.15, sigma=0.3, dt=dt)
    n, burn = 8192, int(8 / (p.theta * dt))  # burn-in: 8 correlation times

    def run(key):
        def body(x, k):
            x2 = ou.step(k, x, p)
            return x2, (x2, x)

        _, (xs, prev) = jax.lax.scan(body, ou.init((n,), p), jax.random.split(key, burn + 400))
        return xs[burn:], prev[burn:]

    xs, prev = jax.jit(run)(jax.random.PRNGKey(0))
    assert xs.dtype == jnp.float32
    var = float(jnp.var(xs))
    np.testing.assert_allclose(var, ou.stationary_variance(p), rtol=0.02)
    np.testing.assert_allclose(float(jnp.mean(xs)), 0.0, atol=0.02)
    lag1 = float(jnp.mean(xs * prev) / jnp.mean(prev * prev))
    np.testing.assert_allclose(lag1, 1 - p.theta * dt, atol=0.005)
    continuous = p.sigma**2 / (2 * p.theta)
    if dt == 1.0:  # the authors' dt = 1: 8 % above the continuous process's sigma^2 / (2 theta)
        np.testing.assert_allclose(ou.stationary_variance(p), p.sigma**2 / (2 * p.theta - p.theta**2))
        assert var > 1.05 * continuous
    else:  # small dt: the continuous limit
        np.testing.assert_allclose(var, continuous, rtol=0.03)
    # reset: the masked processes restart at mu, the others keep their value
    x = jnp.ones((3, 2), jnp.float32)
    np.testing.assert_array_equal(ou.reset(x, jnp.array([True, False, True]), p), [[0, 0], [1, 1], [0, 0]])


def test_replay_sampling_covers_the_buffer():
    E, rows = 4, 10
    buf = replay.init(E * rows + 3, E, {"id": jnp.zeros((), jnp.int32), "x": jnp.zeros(2, jnp.float32)})
    assert buf.capacity_rows == rows and buf.data["x"].dtype == jnp.float32
    insert = jax.jit(replay.insert)
    sample = jax.jit(replay.sample, static_argnums=(2, 3))

    def fill(buf, steps):
        for t in steps:
            ids = t * E + jnp.arange(E, dtype=jnp.int32)
            buf = insert(buf, {"id": ids, "x": jnp.stack([ids, -ids], 1).astype(jnp.float32)})
        return buf

    buf = fill(buf, range(3))  # partly filled: only what was written
    got = np.asarray(sample(buf, jax.random.PRNGKey(0), 4000, 1)["id"])
    assert set(np.unique(got)) == set(range(12))
    buf = fill(buf, range(3, 25))  # wrapped: the newest 10 vector steps (ids 60..99)
    b = sample(buf, jax.random.PRNGKey(1), 20000, 1)
    ids = np.asarray(b["id"]).ravel()
    np.testing.assert_array_equal(np.asarray(b["x"])[0, :, 0], np.asarray(b["id"])[0])  # fields stay together
    counts = np.bincount(ids - 60, minlength=40)
    assert ids.min() == 60 and ids.max() == 99 and np.all(counts > 0)
    chi2 = np.sum((counts - 500.0) ** 2 / 500.0)  # 39 degrees of freedom: 99.9 % quantile is 72
    assert chi2 < 72, chi2
    # workers: worker w draws only from its own environments (the authors' per-process buffers)
    w = np.asarray(sample(buf, jax.random.PRNGKey(2), 2000, 2)["id"]) % E
    assert set(np.unique(w[0])) == {0, 1} and set(np.unique(w[1])) == {2, 3}


def test_resume_equals_uninterrupted_run(tmp_path, monkeypatch):
    """Train, stop with Ctrl-C (SIGINT) mid-episode, resume: equal to the run done in one go. The run folder is
    given as a relative path, as ``python train.py out=outputs/run resume=true`` gives it."""
    monkeypatch.chdir(tmp_path)
    run = Path("run")
    env = PointMass()
    cfg = T.TrainConfig(**{**PM, "episodes": 4, "checkpoint_every": 1})
    whole, _ = T.train(cfg, env, log=quiet)

    def interrupt(step, m):
        if step == 50:
            os.kill(os.getpid(), signal.SIGINT)

    part, summary = T.train(cfg, env, out=run, progress_fn=interrupt, log=quiet)
    assert summary["interrupted"] and int(part.steps) == 50
    assert [p.name for p in ckpt.checkpoints(run / "checkpoints")][-1] == "50"
    resumed, summary = T.train(cfg, env, out=run, resume=True, log=quiet)
    assert not summary["interrupted"] and int(resumed.steps) == 80
    assert leaves_equal(resumed, whole)
    # a fresh run into a folder with checkpoints is refused; more episodes continue the run
    with pytest.raises(ckpt.CheckpointError, match="resume"):
        T.train(cfg, env, out=run, log=quiet)
    longer, _ = T.train(T.TrainConfig(**{**PM, "episodes": 5}), env, out=run, resume=True, log=quiet)
    assert int(longer.steps) == 100


def test_time_budget_checkpoints_and_resume_goes_on(tmp_path):
    """minutes=...: when the budget is spent the run checkpoints and stops; resume=true finishes it, equal to
    the run done in one go."""
    env = PointMass()
    cfg = T.TrainConfig(**{**PM, "episodes": 2})
    whole, _ = T.train(cfg, env, log=quiet)
    part, summary = T.train(dataclasses.replace(cfg, minutes=1e-9), env, out=tmp_path, log=quiet)
    assert summary["timed_out"] and not summary["interrupted"] and 0 < int(part.steps) < int(whole.steps)
    assert ckpt.checkpoints(tmp_path / "checkpoints")[-1].name == str(int(part.steps))
    resumed, summary = T.train(cfg, env, out=tmp_path, resume=True, log=quiet)
    assert not summary["timed_out"] and int(resumed.steps) == int(whole.steps)
    assert leaves_equal(resumed, whole)


def test_checkpoint_errors_and_policy(tmp_path):
    env = PointMass()
    cfg = T.TrainConfig(**{**PM, "episodes": 1})
    state, summary = T.train(cfg, env, out=tmp_path, log=quiet)
    path = Path(summary["checkpoint"])
    # the saved policy: a jitted act(obs) equal to the trained actor
    act = ddpg.load_policy(tmp_path)
    obs = jax.random.normal(jax.random.PRNGKey(0), (7, 4), jnp.float32)
    nets = ddpg.make_networks(4, 2, cfg.hidden)
    np.testing.assert_allclose(act(obs), nets.act(state.learner.actor, obs), rtol=1e-6)
    assert act.mode == "point_mass" and act(obs).shape == (7, 2)
    with pytest.raises(ValueError, match="shape"):
        act(jnp.zeros((3, 5)))
    with pytest.raises(ckpt.CheckpointError, match="'point_mass' policy, not 'position'"):
        ddpg.load_policy(path, mode="position")
    # mismatched setups
    with pytest.raises(ckpt.CheckpointError, match="obs_size"):
        T.train(cfg, PointMass(observation_size=5), out=tmp_path, resume=True, log=quiet)
    with pytest.raises(ckpt.CheckpointError, match="batch_size: 64 -> 32"):
        T.train(T.TrainConfig(**{**PM, "episodes": 2, "batch_size": 32}), env, out=tmp_path, resume=True, log=quiet)
    # a target of other dtypes, a tampered digest, corrupt array files
    leaves, treedef = jax.tree.flatten(state)
    i = next(i for i, x in enumerate(leaves) if x.dtype == jnp.float32)
    wrong = treedef.unflatten([x.astype(jnp.float16) if j == i else x for j, x in enumerate(leaves)])
    with pytest.raises(ckpt.CheckpointError, match="does not match this training setup: .*float32, expected .*float16"):
        ckpt.restore(path, wrong)
    meta_file = path / "meta" / "metadata"  # orbax's JSON item
    meta = json.loads(meta_file.read_text())
    meta_file.write_text(json.dumps({**meta, "digest": {**meta["digest"], "state": "0" * 64}}))
    with pytest.raises(ckpt.CheckpointError, match="corrupt: its state does not match the SHA-256 digest"):
        T.train(cfg, env, out=tmp_path, resume=True, log=quiet)
    meta_file.write_text(json.dumps(meta))
    for f in (path / "state").rglob("*"):
        if f.is_file() and f.parent.name == "d":
            f.write_bytes(f.read_bytes()[: len(f.read_bytes()) // 2])
    with pytest.raises(ckpt.CheckpointError, match="corrupt: cannot read its state"):
        T.train(cfg, env, out=tmp_path, resume=True, log=quiet)
    assert np.allclose(ddpg.load_policy(path)(obs), act(obs))  # the policy item is intact
    # an exported policy: the same actor from one msgpack file; it loads but does not resume
    exported = ckpt.export_policy(path, tmp_path / "export")
    np.testing.assert_array_equal(ddpg.load_policy(exported)(obs), act(obs))
    with pytest.raises(ckpt.CheckpointError, match="cannot resume"):
        ckpt.restore(exported, state)
    data = bytearray((exported / "policy.msgpack").read_bytes())
    data[len(data) // 2] ^= 0xFF
    (exported / "policy.msgpack").write_bytes(bytes(data))
    with pytest.raises(ckpt.CheckpointError, match="corrupt: policy.msgpack does not match its SHA-256"):
        ddpg.load_policy(exported)
    # the meta: another format version, not JSON, network sizes of another shape
    meta_file.write_text(json.dumps({**meta, "version": 99}))
    with pytest.raises(ckpt.CheckpointError, match="format version 99"):
        ddpg.load_policy(path)
    meta_file.write_text("{not json")
    with pytest.raises(ckpt.CheckpointError, match="corrupt: cannot read its meta"):
        ddpg.load_policy(path)
    with pytest.raises(ckpt.CheckpointError, match="no checkpoint"):
        ddpg.load_policy(tmp_path / "nowhere")
    meta_file.write_text(json.dumps({**meta, "networks": {"hidden": [32, 32]}}))
    with pytest.raises(ckpt.CheckpointError, match="shape"):
        ddpg.load_policy(path)


def test_vmap_over_seeds_equals_separate_runs():
    env = PointMass()
    cfg = T.TrainConfig(**{**PM, "num_envs": 4, "batch_size": 16})
    prog = T.make_train_step(env, cfg)
    keys = jnp.stack([jax.random.PRNGKey(0), jax.random.PRNGKey(1)])
    both = jax.jit(jax.vmap(prog.epoch))
    s = jax.vmap(prog.init)(keys)
    for _ in range(3):
        s, m = both(s)
    for i in range(2):
        one = T.run_steps(prog, prog.init(keys[i]), 3)
        for a, b in zip(jax.tree.leaves(one.learner), jax.tree.leaves(s.learner), strict=True):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b)[i], rtol=2e-5, atol=1e-6)
    assert m["reward"].shape == (2,)


TWO_DEVICES = """
import json, sys
import jax, numpy as np
sys.path.insert(0, "tests")
import mjx_dlo
from mjx_dlo.ddpg import train as T
from pointmass import PointMass
assert len(jax.devices()) == 2, jax.devices()
env = PointMass()
cfg = dict(mode="point_mass", num_envs=8, hidden=(32, 32), batch_size=32, updates_per_step=2, workers=2,
           episodes=2, log_every=10, checkpoint_every=0)
one, _ = T.train(T.TrainConfig(**cfg, devices=1), env, log=lambda *_: None)
two, _ = T.train(T.TrainConfig(**cfg, devices=2), env, log=lambda *_: None)
diff = max(float(np.max(np.abs(np.asarray(a) - np.asarray(b)))) for a, b in
           zip(jax.tree.leaves(one.learner), jax.tree.leaves(two.learner)))
print(json.dumps({"diff": diff, "updates": int(two.learner.updates),
                  "env_devices": len(two.env_state.obs.sharding.device_set),
                  "buffer_devices": len(two.buffer.data["obs"].sharding.device_set),
                  "env_shards": [s.data.shape[0] for s in two.env_state.obs.addressable_shards],
                  "same_envs": bool(np.allclose(np.asarray(one.env_state.obs), np.asarray(two.env_state.obs),
                                                atol=1e-5))}))
"""


def test_two_devices_equal_one_device(compile_cache, two_host_devices):
    env = {**os.environ, "XLA_FLAGS": two_host_devices, "PYTHONPATH": str(ROOT),
           "JAX_COMPILATION_CACHE_DIR": compile_cache}
    r = subprocess.run([sys.executable, "-c", TWO_DEVICES], cwd=ROOT, env=env, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["env_devices"] == 2 and out["buffer_devices"] == 2 and out["env_shards"] == [4, 4]
    assert out["updates"] > 50 and out["same_envs"]
    assert out["diff"] < 1e-4, out
