"""mjx_dlo.viz: offscreen renders show the bar where a pinhole projection of its vertices says it is; frame strips,
videos and 3D plots are written and read back."""

from __future__ import annotations

import os
import subprocess
import sys
import warnings
from pathlib import Path

import imageio.v2 as iio2
import imageio.v3 as iio
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mjx_dlo import sim, viz

ROOT = Path(__file__).resolve().parents[1]
W, H = 320, 240
FAST = {"shadows": False, "antialias": False}  # 10x faster in software rendering


def _project(model, state, points: np.ndarray, camera: str) -> np.ndarray:
    """Pixel (column, row) of world points (n, 3) seen from a model camera: a pinhole model written from the
    camera's pose and fovy (independent of MuJoCo's renderer)."""
    m = model.mj_model
    d = mujoco.MjData(m)
    viz.set_data(model, d, np.asarray(state.x), np.asarray(state.q))
    cam = m.camera(camera).id
    rot = d.cam_xmat[cam].reshape(3, 3)  # columns: the camera's x (right), y (up), z (backwards) in world
    local = (points - d.cam_xpos[cam]) @ rot
    f = (H / 2) / np.tan(np.deg2rad(m.cam_fovy[cam]) / 2)
    depth = -local[:, 2]
    return np.stack([W / 2 + f * local[:, 0] / depth, H / 2 - f * local[:, 1] / depth], axis=1)


def _near(pixels: np.ndarray, polyline: np.ndarray, radius: float) -> np.ndarray:
    """Whether each pixel (n, 2) lies within radius of the polyline (k, 2) (pixel centres at +0.5)."""
    p = pixels[:, None, :] + 0.5
    a, b = polyline[None, :-1], polyline[None, 1:]
    t = np.clip(np.sum((p - a) * (b - a), -1) / np.maximum(np.sum((b - a) ** 2, -1), 1e-12), 0, 1)
    dist = np.linalg.norm(p - (a + t[..., None] * (b - a)), axis=-1).min(axis=1)
    return dist < radius


def _axis_pixels(model, state, camera: str, mirrored: bool = False) -> np.ndarray:
    """The bar's axis (layer centroids) projected into the image: (n_layers, 2) pixels. mirrored: its mirror
    image in the (slightly reflective) floor."""
    axis = np.asarray(state.x).reshape(model.flex.n_layers, model.flex.n_per, 3).mean(axis=1)
    if mirrored:
        floor_z = model.mj_model.geom("floor").pos[2]
        axis = axis * [1, 1, -1] + [0, 0, 2 * floor_z]
    return _project(model, state, axis, camera)


def _bent(model):
    """The rest state with the free part of the bar bowed 15 cm sideways (+y, a half sine; ends in place)."""
    s = sim.init(model)
    x = np.asarray(s.x).copy()
    zn = (x[:, 2] - x[:, 2].min()) / np.ptp(x[:, 2])
    x[:, 1] += 0.15 * np.sin(np.pi * zn)
    return s.replace(x=jnp.asarray(x))


def _changed(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(n, 2) (column, row) of the pixels that differ between two frames (H, W, 3)."""
    rows, cols = np.nonzero(np.abs(a.astype(int) - b.astype(int)).sum(-1) > 30)
    return np.stack([cols, rows], axis=1)


@pytest.mark.parametrize("camera", ["front", "side"])
def test_render_shows_the_bar_where_it_projects(model, camera):
    s = sim.init(model)
    frame = viz.render_frames(model, s, camera, W, H, **FAST)
    assert frame.shape == (1, H, W, 3) and frame.dtype == np.uint8
    assert frame.std() > 20  # not blank
    hidden = mujoco.MjvOption()
    hidden.flexgroup[:] = 0
    no_bar = viz.render_frames(model, s, camera, W, H, **FAST, scene_option=hidden)
    axis = _axis_pixels(model, s, camera)
    # The framing: the whole bar is in the image, away from its borders.
    verts = _project(model, s, np.asarray(s.x), camera)
    assert np.all((verts > 5) & (verts < [W - 5, H - 5]))
    changed = _changed(frame[0], no_bar[0])
    bar_px = 1.03 / np.linalg.norm(axis[-1] - axis[0])  # metres per pixel along the bar
    assert len(changed) > 0.5 * (1.03 * 0.05) / bar_px**2  # at least half of the bar's projected area
    radius = 0.05 / bar_px + 3
    on_bar = _near(changed, axis, radius)
    assert on_bar.mean() > 0.6
    # ... and only where the bar or its reflection in the floor projects.
    assert (on_bar | _near(changed, _axis_pixels(model, s, camera, mirrored=True), radius)).mean() > 0.99
    # The bar's colour (rgba 0.95 0.75 0.2): red and green well above blue.
    rgb = frame[0][changed[on_bar, 1], changed[on_bar, 0]].astype(int)
    assert np.median(rgb[:, 0] - rgb[:, 2]) > 60 and np.median(rgb[:, 1] - rgb[:, 2]) > 40


def test_frames_change_where_the_bar_bends(model):
    rest, bent = sim.init(model), _bent(model)
    states = jax.tree.map(lambda a, b: jnp.stack([a, b]), rest, bent)
    frames = viz.render_frames(model, states, "front", W, H, **FAST)
    assert frames.shape == (2, H, W, 3)
    changed = _changed(frames[0], frames[1])
    assert len(changed) > 300
    near = np.zeros(len(changed), bool)
    for state in (rest, bent):
        for mirrored in (False, True):
            near |= _near(changed, _axis_pixels(model, state, "front", mirrored), 8)
    assert near.mean() > 0.99
    # The bow goes to +y, which the front camera shows on the right: the bent bar's pixels move right.
    yellow = lambda f: np.nonzero((f[..., 0].astype(int) - f[..., 2] > 80)[H // 3: 2 * H // 3])[1]  # noqa: E731
    assert yellow(frames[1]).mean() > yellow(frames[0]).mean() + 10
    # A single SimState renders one frame, equal to the same state inside a batch.
    np.testing.assert_array_equal(viz.render_frames(model, bent, "front", W, H, **FAST)[0], frames[1])


def test_goal_points_are_drawn_red_where_they_project(model):
    s = sim.init(model)
    goals = np.asarray(sim.features(model, s)) + np.array([0.0, 0.25, 0.0])  # beside the bar
    plain = viz.render_frames(model, s, "front", W, H, **FAST)[0]
    marked = viz.render_frames(model, s, "front", W, H, **FAST, goal_points=goals)[0]
    for col, row in np.round(_project(model, s, goals, "front")).astype(int):
        r, g, b = marked[row, col].astype(int)
        assert r > 120 and r > 2 * g and r > 2 * b, (col, row, marked[row, col])
        assert np.abs(plain[row, col].astype(int) - marked[row, col]).sum() > 60
    with pytest.raises(ValueError, match="goal_points"):
        viz.render_frames(model, s, goal_points=np.zeros((3, 4, 3)))
    with pytest.raises(ValueError, match="unknown camera"):
        viz.render_frames(model, s, camera="nope")


@pytest.mark.filterwarnings("ignore:os.fork:RuntimeWarning")  # imageio-ffmpeg starts ffmpeg (fork + exec)
def test_frame_strip_and_videos_are_written_and_readable(tmp_path):
    rng = np.random.default_rng(0)
    frames = np.repeat(np.linspace(0, 255, 10).astype(np.uint8)[:, None, None, None], 3, -1)
    frames = np.broadcast_to(frames, (10, 48, 64, 3)).copy()
    frames[:, 10:20, 10:30] = rng.integers(0, 255, 3, dtype=np.uint8)  # a coloured patch
    strip = viz.save_frame_strip(frames, tmp_path / "strip.png", max_frames=4, gap=2)
    back = iio.imread(tmp_path / "strip.png")
    np.testing.assert_array_equal(back, strip)
    assert back.shape == (48, 4 * 64 + 3 * 2, 3)
    idx = viz.subsample(10, 4)
    assert idx[0] == 0 and idx[-1] == 9 and len(idx) == 4
    for k, i in enumerate(idx):
        np.testing.assert_array_equal(back[:, k * 66: k * 66 + 64], frames[i])

    jax.numpy.zeros(1).block_until_ready()  # JAX's threads are running, as in eval.py
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        viz.save_video(frames, tmp_path / "v.mp4", fps=5)
    assert not [w for w in caught if "fork" in str(w.message)]  # ffmpeg's fork + exec is not JAX's deadlock
    with iio2.get_reader(tmp_path / "v.mp4", format="FFMPEG") as reader:
        assert reader.get_meta_data()["fps"] == pytest.approx(5)
        video = np.stack(list(reader.iter_data()))
    assert video.shape == frames.shape
    assert np.abs(video.astype(int) - frames).mean() < 6  # lossy, but the same pictures

    viz.save_video(frames[:, :47, :63], tmp_path / "odd.mp4")  # odd sizes are padded for H.264
    with iio2.get_reader(tmp_path / "odd.mp4", format="FFMPEG") as reader:
        assert reader.get_data(0).shape == (48, 64, 3)

    viz.save_video(frames, tmp_path / "v.gif", fps=10)
    gif = iio.imread(tmp_path / "v.gif")
    assert gif.shape[:3] == (10, 48, 64)
    with pytest.raises(ValueError, match="extension"):
        viz.save_video(frames, tmp_path / "v.avi")


def test_plot_bar_3d_writes_a_png(model, tmp_path):
    s = _bent(model)
    goals = np.asarray(sim.features(model, s)) + 0.05
    path = viz.plot_bar_3d(model, s, goals, tmp_path / "sub" / "bar.png", title="bent")
    img = iio.imread(path)
    assert img.ndim == 3 and img.shape[0] > 200 and img.shape[1] > 200
    assert img[..., :3].std() > 10
    viz.plot_bar_3d(model, s, None, tmp_path / "no_goals.png")
    assert (tmp_path / "no_goals.png").stat().st_size > 1000


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the default headless backend is chosen on Linux")
@pytest.mark.filterwarnings("ignore:os.fork:RuntimeWarning")
def test_rendering_works_with_mujoco_gl_unset():
    """On a dev machine without MUJOCO_GL, viz picks egl / osmesa itself (mujoco is imported before viz)."""
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    code = ("import os, mujoco\nfrom mjx_dlo import sim, viz\nm = sim.load()\n"
            "f = viz.render_frames(m, sim.init(m), shadows=False, antialias=False)\nassert f.std() > 20, f.std()\n"
            "print(os.environ['MUJOCO_GL'])\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env={**env, "PYTHONPATH": str(ROOT)},
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split()[-1] == viz.default_gl_backend()


def test_missing_gl_libraries_give_an_error_naming_the_packages(monkeypatch):
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    monkeypatch.setattr(sys, "platform", "linux")
    monkeypatch.setattr(viz.ctypes.util, "find_library", lambda name: None)
    assert viz.default_gl_backend() is None
    with pytest.raises(RuntimeError, match="libegl1 libegl-mesa0 libgl1-mesa-dri libopengl0.*MUJOCO_GL=egl"):
        viz.ensure_gl()
