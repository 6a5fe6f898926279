"""Plots and rendered frames of the scene: offscreen MuJoCo renders, frame strips, videos, 3D plots.

Rendering uses :class:`mujoco.Renderer` (offscreen OpenGL) on ``SceneModel.mj_model``: each
:class:`mjx_dlo.sim.SimState` is written into a ``MjData`` (arm joints and bar vertices, through
:func:`mjx_dlo.sim.mujoco.to_mujoco`), its kinematics are computed and the scene is drawn from one of the
model's cameras (``front``, ``side`` in ``assets/scene.xml``) or any :class:`mujoco.MjvCamera`.

Headless OpenGL (``MUJOCO_GL``)
-------------------------------
MuJoCo picks its OpenGL backend from the environment variable ``MUJOCO_GL`` when ``mujoco`` is first
imported; with it unset it tries GLFW, which needs a display, and rendering fails on a headless machine.
On Linux, a machine without a GPU renders in software (Mesa llvmpipe) with either

- ``MUJOCO_GL=egl`` and the Debian / Ubuntu packages ``libegl1 libegl-mesa0 libgl1-mesa-dri libopengl0``, or
- ``MUJOCO_GL=osmesa`` and ``libosmesa6``.

Both give the same pixels (in software, about 60 ms per 320x240 frame; 10 ms with ``shadows=False,
antialias=False``).
If ``MUJOCO_GL`` is unset on Linux, the first render (:func:`ensure_gl`) sets it to ``egl`` when libEGL and
libOpenGL are found, else to ``osmesa`` when libOSMesa is found, and makes MuJoCo re-read its GL backend
choice (``mjx_dlo`` has imported ``mujoco`` by then). If neither library is found, or the context cannot be
created, rendering raises a ``RuntimeError`` naming the packages to install. Set ``MUJOCO_GL`` yourself,
before importing ``mujoco``, to choose another backend (``glfw`` with a display, ``egl`` on an NVIDIA GPU).

The matplotlib plots use the Agg canvas directly (no ``pyplot``, no GUI backend).
"""

from __future__ import annotations

import copy
import ctypes.util
import importlib
import os
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path

import imageio.v2 as iio2
import imageio.v3 as iio
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import numpy.typing as npt

from mjx_dlo import sim
from mjx_dlo.sim import flex, scene
from mjx_dlo.sim.mujoco import to_mujoco
from mjx_dlo.sim.scene import SceneModel

#: Debian / Ubuntu packages for headless software rendering, per ``MUJOCO_GL`` value.
GL_PACKAGES = {"egl": "libegl1 libegl-mesa0 libgl1-mesa-dri libopengl0", "osmesa": "libosmesa6"}
_HINT = (
    "Headless rendering needs an OpenGL backend: install the Debian/Ubuntu packages "
    f"'{GL_PACKAGES['egl']}' and set MUJOCO_GL=egl, or install '{GL_PACKAGES['osmesa']}' and set "
    "MUJOCO_GL=osmesa (before mujoco is imported)."
)


def default_gl_backend() -> str | None:
    """The ``MUJOCO_GL`` value to use when it is unset: ``"egl"``, ``"osmesa"`` or None.

    None off Linux (MuJoCo's own default works there with a display) and on a Linux machine where neither
    libEGL + libOpenGL nor libOSMesa is found.
    """
    if not sys.platform.startswith("linux"):
        return None
    if ctypes.util.find_library("EGL") and ctypes.util.find_library("OpenGL"):
        return "egl"
    if ctypes.util.find_library("OSMesa"):
        return "osmesa"
    return None


#: Marker colours (RGBA) and radius (m) of the spheres drawn for goal and feature points.
GOAL_RGBA = (0.9, 0.1, 0.1, 1.0)
FEATURE_RGBA = (0.1, 0.4, 0.95, 1.0)
MARKER_RADIUS = 0.018


def ensure_gl() -> str:
    """Make sure MuJoCo's offscreen renderer has a usable OpenGL backend; return the ``MUJOCO_GL`` in use.

    If ``MUJOCO_GL`` is unset, sets :func:`default_gl_backend`. If ``mujoco`` was imported before the
    variable got its value, MuJoCo's GL context module is re-read so that the renderer uses it.

    Raises:
      RuntimeError: ``MUJOCO_GL`` is unset and no headless OpenGL library is installed (on Linux).
    """
    env = os.environ.get("MUJOCO_GL", "").lower().strip()
    if not env:
        default = default_gl_backend()
        if default is None:
            if sys.platform.startswith("linux"):
                raise RuntimeError(f"MUJOCO_GL is unset and no libEGL/libOpenGL or libOSMesa was found. {_HINT}")
            return env
        os.environ["MUJOCO_GL"] = env = default
    try:
        from mujoco.rendering.classic import gl_context
    except ImportError:  # another MuJoCo layout: trust the import-time choice
        return env
    if getattr(gl_context, "_MUJOCO_GL", env) != env:
        importlib.reload(gl_context)  # mujoco was imported before MUJOCO_GL was set: re-read it
        if hasattr(gl_context, "GLContext"):
            mujoco.GLContext = gl_context.GLContext
    return env


def _open_renderer(m: mujoco.MjModel, width: int, height: int) -> mujoco.Renderer:
    backend = ensure_gl()
    try:
        return mujoco.Renderer(m, height=height, width=width)
    except Exception as err:  # mujoco raises FatalError / ImportError / RuntimeError depending on the backend
        raise RuntimeError(f"cannot open MuJoCo's offscreen renderer (MUJOCO_GL={backend!r}): {err}. {_HINT}") from err


def _camera(m: mujoco.MjModel, camera: str | int | mujoco.MjvCamera) -> str | int | mujoco.MjvCamera:
    if isinstance(camera, str):
        names = [m.camera(i).name for i in range(m.ncam)]
        if camera not in names:
            raise ValueError(f"unknown camera {camera!r}; the model has {names}")
    elif isinstance(camera, int | np.integer) and not -1 <= int(camera) < m.ncam:
        raise ValueError(f"camera index {camera} out of range (the model has {m.ncam} cameras; -1: free)")
    return camera


def _state_arrays(model: SceneModel, states: sim.SimState) -> tuple[np.ndarray, np.ndarray]:
    """(T, nvert, 3) vertex positions and (T, 7) joint angles of a SimState with or without a time axis."""
    x, q = np.asarray(states.x, dtype=float), np.asarray(states.q, dtype=float)
    if x.ndim == 2:
        x, q = x[None], q[None]
    nvert, nq = len(model.vert_order), len(model.arm.qpos_adr)
    if x.ndim != 3 or x.shape[1:] != (nvert, 3) or q.shape != (len(x), nq):
        raise ValueError(f"states must hold x (T, {nvert}, 3) and q (T, {nq}) (or no T axis); "
                         f"got x {x.shape}, q {q.shape}")
    if not (np.isfinite(x).all() and np.isfinite(q).all()):
        raise ValueError("states hold non-finite positions or joint angles")
    return x, q


def _points(points: npt.ArrayLike | None, n_frames: int, name: str) -> np.ndarray | None:
    """(T, k, 3) marker positions from (k, 3) or (T, k, 3), or None."""
    if points is None:
        return None
    p = np.asarray(points, dtype=float)
    if p.ndim == 2:
        p = np.broadcast_to(p, (n_frames, *p.shape))
    if p.ndim != 3 or p.shape[0] != n_frames or p.shape[2] != 3:
        raise ValueError(f"{name} must be (k, 3) or ({n_frames}, k, 3), got {np.shape(points)}")
    if not np.isfinite(p).all():
        raise ValueError(f"{name} holds non-finite values")
    return p


def _add_spheres(scn: mujoco.MjvScene, points: np.ndarray, rgba: Sequence[float], radius: float) -> None:
    """Append one sphere per row of points (k, 3), m, to the scene's geoms (as many as fit)."""
    size, mat, rgba = np.array([radius, 0.0, 0.0]), np.eye(3).ravel(), np.asarray(rgba, dtype=np.float32)
    for p in points:
        if scn.ngeom >= scn.maxgeom:
            return
        mujoco.mjv_initGeom(scn.geoms[scn.ngeom], mujoco.mjtGeom.mjGEOM_SPHERE, size, np.asarray(p), mat, rgba)
        scn.ngeom += 1


def set_data(model: SceneModel, d: mujoco.MjData, x: np.ndarray, q: np.ndarray) -> None:
    """Write vertex positions x (nvert, 3), m (JAX order) and arm joints q (7,), rad into d, with kinematics.

    Runs ``mj_kinematics``, ``mj_comPos``, ``mj_camlight`` and ``mj_flex``: what drawing needs (bodies,
    cameras, lights, flex vertices), without the dynamics of ``mj_forward``.
    """
    m = model.mj_model
    qpos, _ = to_mujoco(model, x, np.zeros_like(x), q)
    d.qpos[:] = qpos
    d.qvel[:] = 0.0
    mujoco.mj_kinematics(m, d)
    mujoco.mj_comPos(m, d)
    mujoco.mj_camlight(m, d)
    mujoco.mj_flex(m, d)


def render_frames(
    model: SceneModel,
    states: sim.SimState,
    camera: str | int | mujoco.MjvCamera = "front",
    width: int = 320,
    height: int = 240,
    *,
    goal_points: npt.ArrayLike | None = None,
    show_features: bool = False,
    marker_radius: float = MARKER_RADIUS,
    shadows: bool = True,
    antialias: bool = True,
    scene_option: mujoco.MjvOption | None = None,
) -> np.ndarray:
    """Render states of the scene offscreen.

    Args:
      model: the scene (``sim.load(...)``).
      states: a :class:`mjx_dlo.sim.SimState` with a leading time axis (x (T, nvert, 3), q (T, 7)) or a
        single one (T = 1). Only ``x`` and ``q`` are used.
      camera: a camera of the model by name (``"front"``, ``"side"``) or index, -1 for MuJoCo's free
        camera, or a :class:`mujoco.MjvCamera`.
      width, height: image size, pixels (larger than the model's offscreen buffer is allowed).
      goal_points: (4, 3) or (T, 4, 3) world positions, m, drawn as red spheres (None: none).
      show_features: also draw the bar's 4 feature points (blue spheres).
      marker_radius: sphere radius, m.
      shadows: False renders without shadow maps, antialias: False without multisampling (in software
        rendering, 320x240: about 60 ms per frame with both, 30 ms without shadows, 10 ms without either).
      scene_option: MuJoCo visualisation options (e.g. hide the flex with ``flexgroup``), default ones if None.
    Returns:
      (T, height, width, 3) uint8 RGB frames.
    Raises:
      ValueError: bad shapes, non-finite states, unknown camera.  RuntimeError: no OpenGL backend (see the
      module docstring).
    """
    x, q = _state_arrays(model, states)
    n = len(x)
    goals = _points(goal_points, n, "goal_points")
    feats = np.asarray(jax.vmap(lambda xt: scene.feature_points(model, xt))(jnp.asarray(x))) if show_features else None
    if width < 1 or height < 1:
        raise ValueError(f"width and height must be positive, got {width}x{height}")
    m = model.mj_model
    if not (shadows and antialias) or width > m.vis.global_.offwidth or height > m.vis.global_.offheight:
        m = _render_copy(m, width, height, shadows, antialias)
    camera = _camera(m, camera)
    d = mujoco.MjData(m)
    frames = np.empty((n, height, width, 3), np.uint8)
    with _open_renderer(m, width, height) as r:
        for t in range(n):
            set_data(model, d, x[t], q[t])
            if scene_option is None:
                r.update_scene(d, camera=camera)
            else:
                r.update_scene(d, camera=camera, scene_option=scene_option)
            if goals is not None:
                _add_spheres(r.scene, goals[t], GOAL_RGBA, marker_radius)
            if feats is not None:
                _add_spheres(r.scene, feats[t], FEATURE_RGBA, marker_radius)
            frames[t] = r.render()
    return frames


def _render_copy(m: mujoco.MjModel, width: int, height: int, shadows: bool, antialias: bool) -> mujoco.MjModel:
    """A copy of m with an offscreen buffer of at least width x height, without shadow map / multisampling."""
    m = copy.deepcopy(m)
    m.vis.global_.offwidth = max(m.vis.global_.offwidth, width)
    m.vis.global_.offheight = max(m.vis.global_.offheight, height)
    if not shadows:
        m.vis.quality.shadowsize = 0
    if not antialias:
        m.vis.quality.offsamples = 0
    return m


def _frames_array(frames: npt.ArrayLike) -> np.ndarray:
    f = np.asarray(frames)
    if f.ndim == 3:
        f = f[None]
    if f.ndim != 4 or f.shape[-1] not in (3, 4) or len(f) == 0:
        raise ValueError(f"frames must be (T, H, W, 3) or (H, W, 3), got {f.shape}")
    if f.dtype != np.uint8:
        f = np.clip(np.round(f * 255.0 if np.issubdtype(f.dtype, np.floating) and f.max() <= 1 else f), 0, 255)
        f = f.astype(np.uint8)
    return f[..., :3]


def subsample(n_frames: int, max_frames: int) -> np.ndarray:
    """Indices of at most max_frames frames of n_frames, evenly spread, first and last included."""
    if n_frames <= max_frames:
        return np.arange(n_frames)
    return np.unique(np.round(np.linspace(0, n_frames - 1, max(max_frames, 1))).astype(int))


def save_frame_strip(frames: npt.ArrayLike, path: str | Path, max_frames: int | None = 8, gap: int = 4) -> np.ndarray:
    """Write frames side by side into one PNG.

    Args:
      frames: (T, H, W, 3) uint8 (or one (H, W, 3) frame).
      path: the .png file (parent folders are created).
      max_frames: keep at most this many, evenly spread over T (first and last kept); None keeps all.
      gap: white pixels between frames.
    Returns:
      the strip, (H, k W + (k - 1) gap, 3) uint8.
    """
    f = _frames_array(frames)
    if max_frames is not None:
        f = f[subsample(len(f), max_frames)]
    h, w = f.shape[1:3]
    strip = np.full((h, len(f) * w + (len(f) - 1) * gap, 3), 255, np.uint8)
    for i, frame in enumerate(f):
        strip[:, i * (w + gap): i * (w + gap) + w] = frame
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    iio.imwrite(path, strip, extension=".png")
    return strip


def save_video(frames: npt.ArrayLike, path: str | Path, fps: float = 10) -> Path:
    """Write frames (T, H, W, 3) uint8 as a video: .mp4 (H.264 through imageio-ffmpeg) or .gif.

    Odd frame sizes are padded by one black row / column for H.264 (yuv420p needs even sizes).

    Raises:
      ValueError: another file extension, or bad frames.
    """
    f = _frames_array(frames)
    path = Path(path)
    ext = path.suffix.lower()
    if ext not in (".mp4", ".gif"):
        raise ValueError(f"unsupported video extension {path.suffix!r} (use .mp4 or .gif)")
    if fps <= 0:
        raise ValueError(f"fps must be positive, got {fps}")
    path.parent.mkdir(parents=True, exist_ok=True)
    if ext == ".gif":
        iio.imwrite(path, f, extension=".gif", duration=1000.0 / fps, loop=0)
        return path
    f = np.pad(f, ((0, 0), (0, f.shape[1] % 2), (0, f.shape[2] % 2), (0, 0)))
    # imageio-ffmpeg starts ffmpeg by fork + exec: the child runs no Python, so JAX's warning that a fork of its
    # threads may deadlock does not apply to it
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r"os\.fork\(\) was called", category=RuntimeWarning)
        with iio2.get_writer(path, format="FFMPEG", mode="I", fps=fps, codec="libx264", macro_block_size=1,
                             ffmpeg_log_level="error") as writer:
            for frame in f:
                writer.append_data(frame)
    return path


def render_episode(
    model: SceneModel,
    states: sim.SimState,
    path: str | Path | None = None,
    *,
    camera: str | int | mujoco.MjvCamera = "front",
    width: int = 320,
    height: int = 240,
    fps: float = 10,
    goal_points: npt.ArrayLike | None = None,
    show_features: bool = True,
    strip_path: str | Path | None = None,
    max_strip_frames: int = 8,
    shadows: bool = True,
    antialias: bool = True,
) -> np.ndarray:
    """Render an episode (states with a time axis) and write it as a video and / or a frame strip.

    Args:
      path: .mp4 or .gif video (None: no video).  strip_path: .png frame strip (None: none).
      other arguments: as :func:`render_frames`, :func:`save_video`, :func:`save_frame_strip`.
    Returns:
      the frames, (T, height, width, 3) uint8.
    """
    frames = render_frames(model, states, camera, width, height, goal_points=goal_points,
                           show_features=show_features, shadows=shadows, antialias=antialias)
    if path is not None:
        save_video(frames, path, fps=fps)
    if strip_path is not None:
        save_frame_strip(frames, strip_path, max_frames=max_strip_frames)
    return frames


# --------------------------------------------------------------------------- matplotlib


def _edges(model: SceneModel) -> np.ndarray:
    """(nedge, 2) unique vertex pairs of the bar's tetrahedra (JAX order)."""
    tets = np.asarray(model.flex.tets)
    e = tets[:, np.asarray(flex.TET_EDGES)].reshape(-1, 2)
    return np.unique(np.sort(e, axis=1), axis=0)


def plot_bar_3d(
    model: SceneModel,
    state: sim.SimState,
    goal_points: npt.ArrayLike | None,
    path: str | Path,
    title: str | None = None,
) -> Path:
    """Plot the bar in 3D (mesh edges, axis through the layer centroids), its 4 feature points and the goals.

    Equal scale on the three axes (each spans at least 0.4 m). Feature point i is joined to goal i by a
    dashed line.

    Args:
      model: the scene.  state: a :class:`mjx_dlo.sim.SimState` (x (nvert, 3), m; tcp_pos (3,) if present).
      goal_points: (4, 3) goal positions, m, or None.
      path: image file (.png; any format matplotlib writes), parent folders created.
      title: figure title.
    Returns:
      the path written.
    """
    from matplotlib.figure import Figure
    from matplotlib.ticker import MaxNLocator
    from mpl_toolkits.mplot3d.art3d import Line3DCollection

    x = np.asarray(state.x, dtype=float)
    if x.shape != (len(model.vert_order), 3):
        raise ValueError(f"state.x must be ({len(model.vert_order)}, 3), got {x.shape}")
    feats = np.asarray(scene.feature_points(model, jnp.asarray(x)))
    goals = None if goal_points is None else np.asarray(goal_points, dtype=float).reshape(-1, 3)
    axis = x[: model.flex.n_layers * model.flex.n_per].reshape(model.flex.n_layers, model.flex.n_per, 3).mean(axis=1)

    fig = Figure(figsize=(5.5, 6.0), dpi=110)
    ax = fig.add_subplot(projection="3d")
    ax.add_collection3d(Line3DCollection(x[_edges(model)], colors=(0.55, 0.55, 0.55, 0.5), linewidths=0.6))
    ax.plot(*axis.T, color=(0.95, 0.65, 0.1), lw=2.5, label="bar axis")
    ax.scatter(*feats.T, color=FEATURE_RGBA[:3], s=36, depthshade=False, label="feature points")
    for i, p in enumerate(feats):
        ax.text(p[0], p[1] - 0.06, p[2] + 0.02, str(i + 1), color=FEATURE_RGBA[:3], fontsize=9, zorder=10)
    pts = [x, feats]
    if goals is not None:
        ax.scatter(*goals.T, color=GOAL_RGBA[:3], marker="x", s=48, depthshade=False, label="goal points")
        for p, g in zip(feats, goals, strict=False):
            ax.plot(*np.stack([p, g]).T, color=GOAL_RGBA[:3], lw=0.8, ls="--")
        pts.append(goals)
    tcp = getattr(state, "tcp_pos", None)
    if tcp is not None and np.shape(tcp) == (3,):
        tcp = np.asarray(tcp, dtype=float)
        ax.scatter(*tcp, color="k", marker="v", s=30, depthshade=False, label="TCP")
        pts.append(tcp[None])
    allp = np.concatenate(pts)
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    span = np.maximum(hi - lo + 0.1, 0.4)
    mid = (lo + hi) / 2
    ax.set_xlim(mid[0] - span[0] / 2, mid[0] + span[0] / 2)
    ax.set_ylim(mid[1] - span[1] / 2, mid[1] + span[1] / 2)
    ax.set_zlim(mid[2] - span[2] / 2, mid[2] + span[2] / 2)
    ax.set_box_aspect(tuple(span))
    for a in (ax.xaxis, ax.yaxis, ax.zaxis):
        a.set_major_locator(MaxNLocator(4))
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]", labelpad=10)
    ax.view_init(elev=15, azim=-50)
    ax.legend(loc="upper left", fontsize=8)
    if title:
        ax.set_title(title)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    return path


# --------------------------------------------------------------------------- CLI


def main(argv: Sequence[str] | None = None) -> None:
    """``python -m mjx_dlo.viz --out scene.png``: render the default scene at rest and after one control step."""
    import argparse

    ap = argparse.ArgumentParser(prog="python -m mjx_dlo.viz", description=main.__doc__)
    ap.add_argument("--out", default="scene.png", help="PNG: front and side views, at rest and bent")
    ap.add_argument("--plot", default=None, help="also write a 3D matplotlib plot of the bent bar here")
    ap.add_argument("--video", default=None, help="also write a .mp4/.gif of the bar being bent (front view)")
    ap.add_argument("--pos", type=float, nargs=3, default=(0.45, 0.2, 0.36), help="TCP target, m")
    ap.add_argument("--width", type=int, default=480)
    ap.add_argument("--height", type=int, default=360)
    args = ap.parse_args(argv)

    model = sim.load()
    rest = sim.init(model)
    bent = sim.move_tcp(model, rest, jnp.asarray(args.pos), jnp.asarray([0.0, 1.0, 0.0, 0.0]))
    if bool(bent.rejected):
        raise SystemExit(f"the command was refused: {sim.REASONS[int(bent.reason)]}")
    both = jax.tree.map(lambda a, b: jnp.stack([a, b]), rest, bent)
    frames = np.concatenate([render_frames(model, both, cam, args.width, args.height, show_features=True)
                             for cam in ("front", "side")])
    save_frame_strip(frames, args.out, max_frames=None)
    print(f"wrote {args.out}: front rest, front bent, side rest, side bent (TCP -> {tuple(args.pos)})")
    if args.plot:
        plot_bar_3d(model, bent, None, args.plot, title=f"TCP at {tuple(args.pos)} m")
        print(f"wrote {args.plot}")
    if args.video:
        path = [rest]
        s = rest
        for k in range(1, 7):
            target = np.asarray(rest.tcp_pos) + (np.asarray(args.pos) - np.asarray(rest.tcp_pos)) * k / 6
            s = sim.move_tcp(model, s, jnp.asarray(target), jnp.asarray([0.0, 1.0, 0.0, 0.0]))
            path.append(s)
        states = jax.tree.map(lambda *a: jnp.stack(a), *path)
        render_episode(model, states, args.video, width=args.width, height=args.height, fps=4)
        print(f"wrote {args.video}")


__all__ = [
    "GL_PACKAGES",
    "default_gl_backend",
    "ensure_gl",
    "set_data",
    "render_frames",
    "render_episode",
    "save_frame_strip",
    "save_video",
    "subsample",
    "plot_bar_3d",
    "main",
]

if __name__ == "__main__":
    main()
