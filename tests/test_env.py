"""The environments (mjx_dlo.envs) and goal sets (mjx_dlo.envs.goals) against the paper's definitions."""

from __future__ import annotations

import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mjx_dlo
from mjx_dlo import envs as env_lib
from mjx_dlo import sim
from mjx_dlo.envs import goals, rewards, workspace
from mjx_dlo.envs.goals.__main__ import main as goals_main


@pytest.fixture(scope="session")
def goal_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("goals")


@pytest.fixture(scope="session")
def seen(model, goal_dir):
    """A small seen set: 7 goals for each of the 8 orientations (56)."""
    return goals.load_or_generate(model, "seen", n_per_zeta=7, folder=goal_dir, progress=False)


@pytest.fixture(scope="session")
def envs(model, seen, goal_dir):
    flat = goals.load_or_generate(model, "seen_flat", n_per_zeta=1, folder=goal_dir, progress=False)
    return {
        "position": mjx_dlo.make("position", goals=seen, model=model),
        "orientation": mjx_dlo.make("orientation", goals=seen, model=model),
        "ac3": mjx_dlo.make("ac3", goals=flat, model=model),
        "ac6": mjx_dlo.make("ac6", goals=flat, model=model),
    }


def np_dtw(a: np.ndarray, b: np.ndarray) -> float:
    """Textbook dynamic time warping with Euclidean cost (independent of rewards.dtw)."""
    m, n = len(a), len(b)
    d = np.full((m + 1, n + 1), np.inf)
    d[0, 0] = 0.0
    for i in range(1, m + 1):
        for j in range(1, n + 1):
            d[i, j] = np.linalg.norm(a[i - 1] - b[j - 1]) + min(d[i - 1, j], d[i, j - 1], d[i - 1, j - 1])
    return float(d[m, n])


@pytest.mark.parametrize("mode, obs, act", [("position", 30, 3), ("orientation", 18, 3), ("ac6", 36, 6),
                                            ("ac3", 30, 3)])
def test_sizes_and_dtypes(envs, mode, obs, act):
    env = envs[mode]
    assert (env.observation_size, env.action_size) == (obs, act)
    s = jax.jit(env.reset)(jax.random.PRNGKey(1))
    s = jax.jit(env.step)(s, 0.5 * jnp.ones(act))
    assert s.obs.shape == (obs,) and s.obs.dtype == jnp.float32 and s.reward.dtype == jnp.float32
    assert np.all(np.isfinite(np.asarray(s.obs)))


def test_task_classes_from_a_callers_goal_set(model, seen, envs):
    """One class per task, built from the caller's GoalSet: the same environment as the registry's make(name),
    state for state, and the registry's names, sizes and errors."""
    built = mjx_dlo.PositionEnv.build(seen, model)
    made = envs["position"]
    same = lambda p, q: jax.tree.all(jax.tree.map(lambda x, y: bool(jnp.array_equal(x, y)), p, q))  # noqa: E731
    a, b = built.reset_to(3), made.reset_to(3)
    action = jnp.array([0.3, -1.0, 0.2])
    assert same(a, b) and same(built.step(a, action), made.step(b, action))
    for mode, cls in env_lib.TASKS.items():
        env = envs[mode]
        assert type(env) is cls and env.mode == mode and env.physical == (mode != "orientation")
    assert envs["ac6"].rotate and not envs["ac3"].rotate and envs["ac3"].box == "flat"
    assert mjx_dlo.ACEnv.build(seen, model).box == "union"  # goals of every orientation: no goal cut out
    with pytest.raises(TypeError, match="GoalSet"):
        mjx_dlo.PositionEnv.build("seen", model)
    with pytest.raises(ValueError, match="one_shot"):
        mjx_dlo.make("position", goals=seen, model=model, one_shot=True)


@pytest.mark.parametrize("name", rewards.NAMES)
def test_reward_equals_metric_from_feature_points(model, seen, name):
    env = mjx_dlo.make("position", goals=seen, model=model, reward=name)
    s = env.step(env.reset(jax.random.PRNGKey(3)), jnp.array([0.4, -0.6, -0.8]))
    f = np.asarray(sim.features(model, s.sim))
    g = np.asarray(s.info["goal"])
    d = np.linalg.norm(f - g, axis=1)
    expected = {"max": d.max(), "mean": d.mean(), "sum": d.sum(), "dtw": np_dtw(f, g)}[name]
    np.testing.assert_allclose(-float(s.reward), expected, rtol=1e-5)
    assert bool(s.done) == (expected < 0.05)


def test_dtw_closed_forms():
    a = jnp.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0]])
    assert float(rewards.dtw(a, a)) == 0.0
    b = jnp.array([[0.0, 0, 0], [0, 0, 0], [1, 0, 0], [2, 0, 0]])  # a with its first point repeated
    assert float(rewards.dtw(a, b)) == pytest.approx(0.0)
    assert float(rewards.dtw(a, a + jnp.array([0, 1.0, 0]))) == pytest.approx(3.0)


def test_success_thresholds_and_episode_length(model, seen):
    g = jax.tree.map(lambda a: a[:1], seen)
    env5 = mjx_dlo.make("position", goals=g, model=model, episode_length=3)
    env3 = mjx_dlo.make("position", goals=g, model=model, delta=0.03)
    assert mjx_dlo.make("orientation", goals=g, model=model).episode_length == 100
    assert env3.episode_length == 300
    s5, s3 = env5.reset_to(0), env3.reset_to(0)
    step5, step3 = jax.jit(env5.step), jax.jit(env3.step)
    for k in range(3):
        assert not bool(s5.truncated)
        # replay the goal's own path: the error shrinks to zero, crossing both thresholds
        a = (g.path[0, k] - s5.sim.tcp_pos) / goals.ACTION_SCALE
        s5, s3 = step5(s5, a), step3(s3, a)
        err = float(s5.metrics["max_error"])
        assert bool(s5.done) == (err < 0.05) and bool(s3.done) == (err < 0.03)
    assert bool(s5.truncated) and int(s5.steps) == 3


def test_replaying_goal_paths_reproduces_goals(envs, seen):
    """The generator and the environment agree: each goal's recorded TCP path, replayed as actions from the
    episode's start, reproduces the goal within 1 mm (50 seen goals, every orientation)."""
    env = envs["position"]
    n, length = 50, seen.path.shape[1]

    def replay(i):
        s = env.reset_to(i)

        def body(s, target):
            return env.step(s, (target - s.sim.tcp_pos) / goals.ACTION_SCALE), None

        s, _ = jax.lax.scan(body, s, seen.path[i])
        return s.metrics["max_error"], s.metrics["rejected"]

    err, rej = jax.jit(jax.vmap(replay))(jnp.arange(n))
    assert length >= 2
    assert float(jnp.max(err)) < 1e-3, np.asarray(err)
    assert float(jnp.sum(rej)) == 0


def test_determinism_and_vmap(envs):
    env = envs["position"]
    reset, step = jax.jit(env.reset), jax.jit(env.step)
    runs = []
    for _ in range(2):
        s = reset(jax.random.PRNGKey(7))
        for a in ([1.0, 0.2, -0.3], [-0.5, 0.5, -1.0]):
            s = step(s, jnp.asarray(a))
        runs.append(np.asarray(s.obs))
    np.testing.assert_array_equal(runs[0], runs[1])
    keys = jax.random.split(jax.random.PRNGKey(0), 1024)
    sb = jax.jit(jax.vmap(env.reset))(keys)
    actions = jax.random.uniform(jax.random.PRNGKey(1), (1024, 3), minval=-1, maxval=1)
    sb = jax.jit(jax.vmap(env.step))(sb, actions)
    assert sb.obs.shape == (1024, 30)
    assert np.all(np.isfinite(np.asarray(sb.obs)))
    assert float(sb.metrics["diverged"].sum()) == 0
    assert len(np.unique(np.asarray(sb.info["goal_index"]))) > 40  # goals are drawn from the whole set


def test_step_batch_equals_vmap(envs):
    """Env.step_batch (the packed settle of sim.move_tcp_batch) equals jax.vmap(env.step)."""
    for mode in ("position", "ac6"):
        env = envs[mode]
        sb = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(3), 48))
        actions = jax.random.uniform(jax.random.PRNGKey(4), (48, env.action_size), minval=-1, maxval=1)
        a = jax.jit(jax.vmap(env.step))(sb, actions)
        b = jax.jit(lambda s, u, e=env: e.step_batch(s, u, chunk=16))(sb, actions)
        leaves = jax.tree_util.tree_flatten_with_path(a)[0]
        for (path, x), y in zip(leaves, jax.tree.leaves(b), strict=True):
            # Every leaf to 1e-12 but the equilibrium's net force, a round-off quantity: the chunks of 2-16
            # compile to other vector code than the batch of 48, so x differs by an ulp (measured 1.1e-16 m)
            # and the net force, a sum of ~10 N elastic terms, by up to 6e-12 N (the equilibrium tolerance
            # is 1e-6 N).
            tol = 1e-9 if "residual" in jax.tree_util.keystr(path) else 1e-12
            np.testing.assert_allclose(np.asarray(x, float), np.asarray(y, float), atol=tol, err_msg=str(path))


def test_commands_are_clipped_to_the_pose_box(envs):
    env = envs["ac3"]
    step = jax.jit(env.step)
    s = env.reset_to(0)
    for _ in range(4):  # push up: home is on the box's top face, so z must not rise
        s = step(s, jnp.array([0.0, 0.0, 1.0]))
    assert float(s.sim.tcp_pos[2]) <= 0.521 + 1e-6


def test_ac_pose_box_cuts_no_goal_out(model, seen, envs):
    """AC3 / AC6 on the MultiAC6 goals (the paper's protocol) clip commands to the union of the pose boxes,
    which holds every goal's TCP; on the zeta = 0 goals they keep the authors' flat box; an unknown rule is an
    error."""
    env = mjx_dlo.make("ac3", goals=seen, model=model)
    assert env.box == "union" and envs["ac3"].box == "flat"
    np.testing.assert_allclose(envs["ac3"].pose_box[0], workspace.FLAT_POSE_BOX)
    lo, hi = env.pose_box[0]
    tcp = np.asarray(seen.tcp_pos)
    assert np.all(tcp >= lo - 1e-9) and np.all(tcp <= hi + 1e-9)
    flat = workspace.FLAT_POSE_BOX
    # the shipped large test set: the flat box would cut many of its goals out, the union none
    large = np.asarray(goals.load_or_generate(model, "large", folder=None, progress=False).tcp_pos)
    outside = np.any((large < flat[0]) | (large > flat[1]), axis=-1)
    assert outside.mean() > 0.1, outside.mean()
    assert np.all(large >= lo - 1e-9) and np.all(large <= hi + 1e-9)
    for z in workspace.ZETAS:  # the union holds every orientation's box
        b = workspace.pose_box(z)
        assert np.all(b[0] >= lo) and np.all(b[1] <= hi)
    far = jnp.array([1.0, 1.0, -1.0])  # a command far outside: clipped onto the union's corner
    target, _ = env.command(jnp.array([0.6, 0.45, 0.25]), jnp.zeros(3), far, jnp.int32(0))
    np.testing.assert_allclose(np.asarray(target), [min(0.645, hi[0]), min(0.495, hi[1]), max(0.205, lo[2])])
    with pytest.raises(ValueError, match="pose-box rule"):
        mjx_dlo.make("ac3", goals=seen, model=model, box="nowhere")


def test_orientation_agent_definitions(envs):
    env = envs["orientation"]
    s = env.reset_to(0)
    zeta = np.asarray(s.info["zeta"])
    assert np.allclose(np.asarray(s.obs[3:6]), zeta) and np.allclose(np.asarray(s.obs[:3]), 0.0)
    step = jax.jit(env.step)
    for _ in range(15):  # steer toward zeta at full speed: 0.045 rad per step reaches 0.5 rad in 12 steps
        s = step(s, jnp.asarray(np.sign(zeta - np.asarray(s.info["theta"]))))
    theta = np.asarray(s.info["theta"])
    rmse = np.sqrt(np.mean((theta - zeta) ** 2))
    assert float(s.reward) == pytest.approx(-rmse, abs=1e-6)
    assert bool(s.done) == (rmse < np.deg2rad(3))
    one = env_lib.make("orientation", goals=env.goals, model=env.model, one_shot=True)
    s = one.step(one.reset_to(0), jnp.asarray(zeta))  # the authors' one-shot variant: angles = action
    assert bool(s.done) and float(s.reward) == pytest.approx(0.0, abs=1e-7)


def test_bad_input(model, seen, envs, tmp_path):
    env = envs["position"]
    with pytest.raises(ValueError, match="NaN"):
        env_lib.check_action(env, [np.nan, 0, 0])
    with pytest.raises(ValueError, match="shape"):
        env_lib.check_action(env, [0.0, 0.0])
    s = env.step(env.reset_to(0), jnp.array([jnp.nan, jnp.inf, 0.0]))  # inside jit: treated as zero
    assert np.all(np.isfinite(np.asarray(s.obs)))
    with pytest.raises(ValueError, match="unknown mode"):
        mjx_dlo.make("walk", goals=seen, model=model)
    with pytest.raises(ValueError, match="unknown reward"):
        mjx_dlo.make("position", goals=seen, model=model, reward="l2")
    with pytest.raises(ValueError, match="unknown goal set"):
        mjx_dlo.make("position", goals="nonsense", model=model)
    with pytest.raises(FileNotFoundError):
        goals.load(tmp_path / "missing.npz")
    f = goals.save(tmp_path / "g.npz", seen, model, {"note": "test"})
    other = sim.load(length=0.8)
    with pytest.raises(ValueError, match="another scene"):
        goals.load(f, other)
    assert len(goals.load(f, model)) == len(seen)
    # a set records the control-step options it was made with; another model's options are refused, and a set
    # made with other options is named apart in the cache
    converged = model.replace(opt=sim.CONVERGED_PATH)
    with pytest.raises(ValueError, match="other control-step options.*xtol_path"):
        goals.load(f, converged)
    assert goals.set_path("seen", converged, 0, 7, "paths", tmp_path) != goals.set_path("seen", model, 0, 7, "paths",
                                                                                        tmp_path)
    assert goals.set_path("seen", model.replace(opt=sim.Options()), 0, 7, "paths", tmp_path).name == \
        goals.file_name("seen", model, 0, 7, "paths")
    bad = tmp_path / "corrupt.npz"
    bad.write_bytes(f.read_bytes()[:200])
    with pytest.raises(ValueError, match="corrupt"):
        goals.load(bad, model)
    with pytest.raises(ValueError, match=r"\(N, 4, 3\)"):
        goals.goal_set(np.zeros((3, 4)))


def test_goal_cache_names_the_simulator_version(model, monkeypatch, tmp_path):
    """A cached goal set is named by the simulator version (mjx_dlo.version.SIM_VERSION): a set made by
    another version is not reused, and a file of another version is refused with the way to regenerate."""
    path = goals.set_path("seen", model, 0, 7, "paths", tmp_path)
    assert f"-sim{goals.SIM_VERSION}-" in path.name
    monkeypatch.setattr(goals, "SIM_VERSION", goals.SIM_VERSION + 1)
    assert goals.set_path("seen", model, 0, 7, "paths", tmp_path) != path


def test_user_goals(model):
    """Users can pass their own shapes (e.g. motion capture), orientation 0 by default."""
    start = goals.start_state(model, jnp.zeros(2))  # where an ac3 episode starts (settled under gravity)
    pts = np.asarray(sim.features(model, start))[None] + np.array([0.01, 0.0, 0.0])
    env = mjx_dlo.make("ac3", goals=goals.goal_set(pts), model=model)
    s = env.reset_to(0)
    assert float(s.metrics["max_error"]) == pytest.approx(0.01, abs=1e-9)


def test_generation_is_deterministic_and_offers_the_papers_procedure(model, goal_dir):
    a = goals.generate(model, "seen_flat", n_per_zeta=1, seed=5, progress=False)
    b = goals.generate(model, "seen_flat", n_per_zeta=1, seed=5, progress=False)
    np.testing.assert_array_equal(np.asarray(a.points), np.asarray(b.points))
    c = goals.generate(model, "seen_flat", n_per_zeta=1, seed=6, progress=False)
    assert not np.allclose(np.asarray(a.points), np.asarray(c.points))
    box = np.asarray([[0.454, -0.2, 0.271], [0.604, 0.2, 0.521]])  # the small zeta = 0 goal box
    assert np.all((np.asarray(a.tcp_pos) >= box[0] - 1e-6) & (np.asarray(a.tcp_pos) <= box[1] + 1e-6))
    seq = goals.generate(model, "seen_flat", n_per_zeta=1, seed=5, procedure="sequential", progress=False)
    assert len(seq) == 8 and np.all(np.isfinite(np.asarray(seq.points)))
    assert np.all((np.asarray(seq.tcp_pos) >= box[0] - 1e-6) & (np.asarray(seq.tcp_pos) <= box[1] + 1e-6))
    with pytest.raises(ValueError, match="procedure"):
        goals.generate(model, "seen_flat", n_per_zeta=1, procedure="teleport")


def test_generate_cli_makes_the_sets_of_another_scene(model, tmp_path, capsys):
    """``python -m mjx_dlo.envs.goals generate --mesh M``: the set is made on that scene (its hash names the
    file, and it loads there and not on the default scene); an unknown mesh is a usage error."""
    other = sim.load(mesh="3x5")
    goals_main(["generate", "seen_flat", "--n-per-zeta", "1", "--mesh", "3x5", "--out", str(tmp_path)])
    path = goals.set_path("seen_flat", other, 0, 1, "paths", tmp_path)
    assert str(path) in capsys.readouterr().out
    assert len(goals.load(path, other)) == 8
    with pytest.raises(ValueError, match="another scene"):
        goals.load(path, model)
    with pytest.raises(SystemExit) as exit_:
        goals_main(["generate", "seen", "--mesh", "9q"])
    assert exit_.value.code == 2 and "unknown mesh '9q'" in capsys.readouterr().err


def test_goals_cli_runs_as_a_module_once():
    """``python -m mjx_dlo.envs.goals`` runs its command line without runpy's warning that the module was
    already imported (which would run it twice, as ``__main__`` and as itself, with two ``GoalSet`` classes)."""
    r = subprocess.run([sys.executable, "-W", "error::RuntimeWarning", "-m", "mjx_dlo.envs.goals", "--help"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "generate" in r.stdout and "RuntimeWarning" not in r.stderr


@pytest.mark.parametrize("mode", ["position", "ac6"])
def test_eager_reset_and_step_compile_once(envs, mode):
    """env.reset / env.step called eagerly in a Python loop compile on the first call and reuse that program
    (one per method and environment): no new programs, no growth in the process's memory mappings, and the
    same states as the jitted methods; under a caller's jit / vmap they trace as before."""

    def maps() -> int:
        with open("/proc/self/maps") as f:
            return sum(1 for _ in f)

    env = envs[mode]
    a = jnp.full((env.action_size,), 0.3)
    s = env.step(env.reset(jax.random.PRNGKey(0)), a)
    programs, mapped = len(env.programs), maps()
    for k in range(20):
        s = env.step(env.reset(jax.random.PRNGKey(k)) if k % 5 == 0 else s, a * (-1) ** k)
    assert len(env.programs) == programs == 2
    assert maps() - mapped < 100, maps() - mapped
    start = jax.jit(env.reset)(jax.random.PRNGKey(3))
    np.testing.assert_allclose(env.reset(jax.random.PRNGKey(3)).obs, start.obs, atol=1e-6)
    np.testing.assert_allclose(env.step(start, a).obs, jax.jit(env.step)(start, a).obs, atol=1e-6)
    batch = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(2), 2))  # traced: no eager program
    assert batch.obs.shape == (2, env.observation_size) and len(env.programs) == programs
