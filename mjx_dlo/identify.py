"""Identify a bar's material from measured shapes: least squares by gradient through the settled bar.

A user with a real bar records pairs of (gripper pose, the 4 marker positions), and where the arm measures it
the force the gripper holds the bar with (a Panda estimates it from its joint torques). :func:`fit` finds the
Young's modulus and mass for which the simulator's settled bars (:mod:`mjx_dlo.sim.implicit`: the derivatives
of each equilibrium with respect to the material are one solve with its factorised Hessian) match them, with
optax's L-BFGS on the logarithms of the parameters.

Poisson's ratio can be fitted too (``params=("young", "mass", "poisson")``).

What shapes can tell: the settled bar balances elastic forces, proportional to E, against its weight,
proportional to the mass m, with its ends placed by the clamp and the gripper. So (c E, c m) settles to the
same shape for every c: shapes alone determine E / m, not both (:func:`check_identifiable` says so before a
fit). The gripper force fixes the scale; without it, fix one of the two (a bar is easily weighed) and fit the
other.

    obs = identify.simulate(sim.load(young=0.59e6, mass=0.25), poses)       # or identify.load("bar.npz")
    result = identify.fit(sim.load(), obs)                                  # from the default 2.5 MPa, 0.2 kg
    result.young, result.mass, result.rms_mm

``python -m mjx_dlo.identify`` runs it on synthetic observations of a bar with a known material (noise-free
and with marker noise) and plots the fit.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from mjx_dlo import sim
from mjx_dlo.sim import flex, implicit, scene, statics
from mjx_dlo.sim.scene import SceneModel
from mjx_dlo.sim.transforms import quat_to_mat

#: The material parameters :func:`fit` can fit (names of :func:`mjx_dlo.sim.with_material`'s arguments), and
#: those it fits by default.
PARAMETERS = ("young", "mass", "poisson")
DEFAULT_PARAMETERS = ("young", "mass")
#: Measurement noise the residuals are scaled by: markers 1 mm, gripper force 0.05 N.
SIGMA_POINTS, SIGMA_FORCE = 1e-3, 0.05


@struct.dataclass
class Observations:
    """N measured equilibria of one bar.

    Attributes:
      tcp_pos: (N, 3) TCP positions, m.  tcp_quat: (N, 4) TCP orientations, wxyz.
      points: (N, 4, 3) the feature points (markers), m.
      force: (N, 3) the force the gripper applies to the bar, N; None when not measured.
    """

    tcp_pos: jax.Array
    tcp_quat: jax.Array
    points: jax.Array
    force: jax.Array | None = None

    def __len__(self) -> int:
        return int(self.tcp_pos.shape[0])


@dataclasses.dataclass
class Fit:
    """The result of :func:`fit`: fitted values, start, the history of every iteration and the final residuals.

    Attributes:
      values: parameter -> fitted value (Pa, kg, Poisson's ratio).  start: parameter -> the model's value the fit
        started from.
      history: (iterations + 1, len(fitted)) the fitted values after each iteration (row 0: the start).
      loss: (iterations + 1,) the loss (half the mean squared scaled residual) at each row of ``history``.
      points: (N, 4, 3) the fitted model's feature points, m.  force: (N, 3) its gripper forces, N.
      rms_mm: RMS of the marker residuals, mm.  rms_force: RMS of the force residuals, N (None unmeasured).
    """

    values: dict
    start: dict
    history: np.ndarray
    loss: np.ndarray
    points: np.ndarray
    force: np.ndarray
    rms_mm: float
    rms_force: float | None

    @property
    def young(self) -> float:
        return float(self.values.get("young", self.start.get("young")))

    @property
    def mass(self) -> float:
        return float(self.values.get("mass", self.start.get("mass")))


def grip_force(model: SceneModel, x: jax.Array) -> jax.Array:
    """(3,) N, the force the gripper applies to a bar settled at ``x`` (nvert, 3): it balances the elastic and
    gravity forces on the held layer."""
    fm = model.flex
    f = flex.elastic_force(fm, x) + flex.gravity_force(fm)
    return -jnp.sum(f[fm.held], axis=0)


def equilibrium(model: SceneModel, x: jax.Array, tcp_pos: jax.Array, tcp_quat: jax.Array) -> jax.Array:
    """(nvert, 3) the bar settled with the TCP at (``tcp_pos`` (3,), ``tcp_quat`` (4,)), warm-started at ``x``,
    with the derivatives of the equilibrium with respect to the model's arrays (implicit function theorem)."""
    held = scene.held_positions(model, tcp_pos, quat_to_mat(tcp_quat / jnp.linalg.norm(tcp_quat)))
    still = jax.lax.stop_gradient
    y, _ = statics.solve_static(still(model.flex), still(x), still(held), xtol=1e-10, max_iter=100)
    return implicit.at_equilibrium(model.flex, still(y), held)


def _measure(model: SceneModel, x: jax.Array) -> tuple[jax.Array, jax.Array]:
    return scene.feature_points(model, x), grip_force(model, x)


def reach(model: SceneModel, tcp_pos, tcp_quat) -> jax.Array:
    """(N, nvert, 3) the bars settled at each pose (N, 3), (N, 4), each reached by one control step from the
    bar at rest (:func:`mjx_dlo.sim.move_tcp`, so its branch is the one the path leads to); ValueError when the
    arm refuses a pose."""
    s0 = sim.init(model)
    states = jax.jit(jax.vmap(lambda p, q: sim.move_tcp(model, s0, p, q)))(jnp.asarray(tcp_pos, jnp.float64),
                                                                        jnp.asarray(tcp_quat, jnp.float64))
    bad = np.flatnonzero(np.asarray(states.rejected))
    if bad.size:
        raise ValueError(f"the arm cannot reach poses {bad.tolist()} (or the bar found no equilibrium there)")
    return states.x


def simulate(model: SceneModel, tcp_pos, tcp_quat, *, noise_mm: float = 0.0, noise_force: float = 0.0,
             with_force: bool = True, seed: int = 0) -> Observations:
    """Observations of ``model``'s bar at the poses (N, 3), (N, 4): its settled feature points and gripper
    forces, with Gaussian noise of ``noise_mm`` (mm, per coordinate) and ``noise_force`` (N) added."""
    x = reach(model, tcp_pos, tcp_quat)
    points, force = jax.vmap(lambda y: _measure(model, y))(x)
    rng = np.random.default_rng(seed)
    points = np.asarray(points) + rng.normal(0.0, noise_mm * 1e-3, points.shape)
    force = np.asarray(force) + rng.normal(0.0, noise_force, force.shape)
    return Observations(jnp.asarray(tcp_pos, jnp.float64), jnp.asarray(tcp_quat, jnp.float64),
                        jnp.asarray(points), jnp.asarray(force) if with_force else None)


def random_poses(model: SceneModel, n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """``n`` gripper poses ((n, 3) m, (n, 4) wxyz) spread over the workspace's orientations and pose boxes
    (:data:`mjx_dlo.envs.workspace.ZETAS`): a measurement campaign's poses, uniform in each box's middle half."""
    from mjx_dlo.envs import workspace

    rng = np.random.default_rng(seed)
    zetas = np.asarray(workspace.ZETAS)[np.arange(n) % len(workspace.ZETAS)]
    pos, quat = [], []
    for z in zetas:
        lo, hi = np.asarray(workspace.pose_box(z), np.float64)
        mid, half = (lo + hi) / 2, (hi - lo) / 4
        pos.append(rng.uniform(mid - half, mid + half))
        quat.append(np.asarray(workspace.tcp_quat(jnp.asarray([z[0], z[1], 0.0], jnp.float64))))
    return np.stack(pos), np.stack(quat)


def check_identifiable(params, obs: Observations) -> None:
    """ValueError when ``params`` cannot be told apart by ``obs``: E and m together need the gripper force."""
    params = tuple(params)
    unknown = [p for p in params if p not in PARAMETERS]
    if unknown or not params or len(set(params)) != len(params):
        raise ValueError(f"fit a non-empty subset of {PARAMETERS}, got {params}")
    if set(params) == {"young", "mass"} and obs.force is None:
        raise ValueError("shapes alone determine only young / mass (a bar with both scaled by c settles to the same "
                         "shape): measure the gripper force, or fix one of them (params=('young',) with the bar's "
                         "mass in the model)")


def _value(name: str, start: float, t):
    """The parameter ``name`` at the unconstrained coordinate ``t`` (0 at ``start``): E and m by their logarithms,
    Poisson's ratio by the logit of 2 nu (it stays in (0, 0.5))."""
    if name == "poisson":
        return 0.5 * jax.nn.sigmoid(t + jnp.log(start / (0.5 - start)))
    return start * jnp.exp(t)


def fit(model: SceneModel, obs: Observations, params=DEFAULT_PARAMETERS, *, iterations: int = 40,
        sigma_points: float = SIGMA_POINTS, sigma_force: float = SIGMA_FORCE, xtol: float = 1e-9,
        progress: bool = True) -> Fit:
    """Fit ``params`` (:data:`PARAMETERS`) of ``model``'s bar to ``obs`` by L-BFGS (optax) on their logarithms
    (Poisson's ratio: the logit of twice it).

    The loss is half the mean over observations of the squared marker residuals over ``sigma_points`` (m) plus,
    when measured, the squared force residuals over ``sigma_force`` (N). Each evaluation settles every
    observation's bar, warm-started at the last iterate's equilibrium (the branch stays the one the first
    control step from rest led to), and its gradient is one reverse solve per bar (implicit function theorem).
    Stops after ``iterations`` or once an iteration changes no parameter by more than ``xtol`` (relative).
    """
    import optax
    from tqdm import tqdm

    check_identifiable(params, obs)
    params = tuple(params)
    start = {p: float(getattr(model.params, p)) for p in PARAMETERS}
    force_w = 0.0 if obs.force is None else 1.0
    force_obs = jnp.zeros_like(obs.tcp_pos) if obs.force is None else jnp.asarray(obs.force, jnp.float64)

    def material(theta):
        return sim.with_material(model, **{p: _value(p, start[p], theta[i]) for i, p in enumerate(params)})

    def residuals(theta, warm):
        m = material(theta)
        x = jax.vmap(lambda w, p, q: equilibrium(m, w, p, q))(warm, obs.tcp_pos, obs.tcp_quat)
        points, force = jax.vmap(lambda y: _measure(m, y))(x)
        return (points - obs.points) / sigma_points, (force - force_obs) / sigma_force, x

    def loss(theta, warm):
        rp, rf, x = residuals(theta, warm)
        n = rp.shape[0]
        value = 0.5 * (jnp.sum(rp**2) + force_w * jnp.sum(rf**2)) / n
        return value, jax.lax.stop_gradient(x)

    solver = optax.lbfgs()

    @jax.jit
    def step(theta, state, warm):
        (value, x), grad = jax.value_and_grad(loss, has_aux=True)(theta, warm)
        updates, state = solver.update(grad, state, theta, value=value, grad=grad,
                                       value_fn=lambda t: loss(t, x)[0])
        return optax.apply_updates(theta, updates), state, x, value

    theta = jnp.zeros(len(params), jnp.float64)
    state = solver.init(theta)
    warm = reach(model, obs.tcp_pos, obs.tcp_quat)
    def values(theta) -> np.ndarray:
        return np.array([float(_value(p, start[p], theta[i])) for i, p in enumerate(params)])

    hist, losses = [values(theta)], []
    with tqdm(total=iterations, desc="identify", unit="it", disable=not progress, dynamic_ncols=True) as bar:
        for _ in range(iterations):
            new, state, warm, value = step(theta, state, warm)
            losses.append(float(value))
            if not np.all(np.isfinite(np.asarray(new))):
                at = dict(zip(params, hist[-1].tolist(), strict=True))
                raise RuntimeError(f"the fit diverged from {at}: check the observations' units (m, N) and poses")
            moved = float(np.max(np.abs(np.asarray(new - theta))))
            theta = new
            hist.append(values(theta))
            bar.set_postfix(loss=f"{losses[-1]:.3g}", **{p: f"{hist[-1][i]:.4g}"
                                                          for i, p in enumerate(params)})
            bar.update(1)
            if moved <= xtol:
                break
    rp, rf, _ = jax.jit(residuals)(theta, warm)
    losses.append(float(0.5 * (jnp.sum(rp**2) + force_w * jnp.sum(rf**2)) / rp.shape[0]))
    history = np.stack(hist)
    fitted = {p: float(history[-1, i]) for i, p in enumerate(params)}
    points = np.asarray(obs.points) + np.asarray(rp) * sigma_points
    force = np.asarray(force_obs) + np.asarray(rf) * sigma_force
    return Fit(values=fitted, start=start, history=history, loss=np.asarray(losses), points=points, force=force,
               rms_mm=float(1e3 * sigma_points * np.sqrt(np.mean(np.asarray(rp) ** 2))),
               rms_force=None if obs.force is None else float(sigma_force * np.sqrt(np.mean(np.asarray(rf) ** 2))))


def save(obs: Observations, path: str | Path) -> Path:
    """Write observations to ``path`` (.npz: tcp_pos, tcp_quat, points and, if measured, force)."""
    path = Path(path)
    arrays = {k: np.asarray(getattr(obs, k)) for k in ("tcp_pos", "tcp_quat", "points")}
    if obs.force is not None:
        arrays["force"] = np.asarray(obs.force)
    np.savez(path, **arrays)
    return path


def load(path: str | Path) -> Observations:
    """Observations from an .npz file written by :func:`save` (or by hand with the same arrays); ValueError for a
    missing file, missing arrays, wrong shapes or non-finite values."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"no observation file {path}")
    try:
        with np.load(path) as f:
            data = {k: np.asarray(f[k], np.float64) for k in f.files}
    except (OSError, ValueError, KeyError) as e:
        raise ValueError(f"{path} is not a readable .npz file of observations: {e}") from e
    missing = [k for k in ("tcp_pos", "tcp_quat", "points") if k not in data]
    if missing:
        raise ValueError(f"{path} lacks the arrays {missing} (tcp_pos (N, 3), tcp_quat (N, 4), points (N, 4, 3))")
    n = len(data["tcp_pos"])
    shapes = {"tcp_pos": (n, 3), "tcp_quat": (n, 4), "points": (n, 4, 3), "force": (n, 3)}
    for k, v in data.items():
        if k in shapes and (v.shape != shapes[k] or not np.all(np.isfinite(v))):
            raise ValueError(f"{path}: {k} must be finite with shape {shapes[k]}, got {v.shape}")
    return Observations(*(jnp.asarray(data[k]) for k in ("tcp_pos", "tcp_quat", "points")),
                        force=jnp.asarray(data["force"]) if "force" in data else None)


def plot(result: Fit, obs: Observations, path: str | Path, truth: dict | None = None, title: str = "") -> Path:
    """Two panels: each fitted parameter over the iterations (relative to ``truth`` when known), and the
    observed against the fitted marker positions (x and z of every marker, m)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    names = list(result.values)
    for i, p in enumerate(names):
        ref = truth.get(p) if truth else None
        y = result.history[:, i] / (ref if ref else result.start[p])
        a.plot(np.arange(len(y)), y, marker="o", ms=3, label=f"{p} / {'truth' if ref else 'start'}")
    a.axhline(1.0, color="k", lw=0.8)
    a.set_xlabel("L-BFGS iteration")
    a.set_ylabel("fitted / reference")
    a.set_yscale("log")
    a.legend()
    a.set_title("parameters")
    o, f = np.asarray(obs.points), result.points
    b.scatter(o[..., 0].ravel(), o[..., 2].ravel(), s=18, label="observed", facecolors="none", edgecolors="C0")
    b.scatter(f[..., 0].ravel(), f[..., 2].ravel(), s=6, color="C3", label=f"fitted (RMS {result.rms_mm:.2f} mm)")
    b.set_xlabel("x (m)")
    b.set_ylabel("z (m)")
    b.set_aspect("equal")
    b.legend()
    b.set_title("markers")
    fig.suptitle(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m mjx_dlo.identify", description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", help="observations (.npz: tcp_pos, tcp_quat, points[, force]); default: synthetic ones "
                                   "of a bar with --young and --mass")
    ap.add_argument("--young", type=float, default=0.59e6, help="synthetic bar's Young's modulus, Pa")
    ap.add_argument("--mass", type=float, default=0.25, help="synthetic bar's mass, kg")
    ap.add_argument("--shapes", type=int, default=20, help="synthetic observations")
    ap.add_argument("--noise-mm", type=float, nargs="+", default=[0.0, 1.0],
                    help="marker noise of the synthetic observations, mm (one fit each)")
    ap.add_argument("--noise-force", type=float, default=0.0, help="gripper-force noise, N")
    ap.add_argument("--no-force", action="store_true", help="observations without the gripper force")
    ap.add_argument("--params", nargs="+", default=list(DEFAULT_PARAMETERS), choices=PARAMETERS)
    ap.add_argument("--poisson", type=float, help="synthetic bar's Poisson's ratio (default the scene's)")
    ap.add_argument("--iterations", type=int, default=40)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--plot", help="write the fit's figure here (.png)")
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    model = sim.load()
    try:
        if args.data:
            runs = [("data", load(args.data), None)]
        else:
            if args.shapes < 1 or min(args.noise_mm) < 0 or args.young <= 0 or args.mass <= 0:
                ap.error("--shapes, --young and --mass must be positive, --noise-mm non-negative")
            truth = {"young": args.young, "mass": args.mass, "poisson": args.poisson or model.params.poisson}
            if not 0.0 < truth["poisson"] < 0.5:
                ap.error("--poisson must be in (0, 0.5)")
            true_model = sim.load(**truth)
            pos, quat = random_poses(model, args.shapes, args.seed)
            runs = [(f"{n:g} mm noise", simulate(true_model, pos, quat, noise_mm=n, noise_force=args.noise_force,
                                                 with_force=not args.no_force, seed=args.seed), truth)
                    for n in args.noise_mm]
        print(f"start: young {model.params.young:.4g} Pa, mass {model.params.mass:.4g} kg, poisson "
              f"{model.params.poisson:.3g}")
        for label, obs, truth in runs:
            res = fit(model, obs, args.params, iterations=args.iterations, progress=not args.no_progress)
            err = "".join(f", {p} error {100 * (v / truth[p] - 1):+.3f} %" for p, v in res.values.items()) \
                if truth else ""
            force = "" if res.rms_force is None else f", force RMS {res.rms_force:.3g} N"
            print(f"{label}: {len(obs)} shapes, " + ", ".join(f"{p} {v:.5g}" for p, v in res.values.items())
                  + f"{err}; marker RMS {res.rms_mm:.3f} mm{force}; {len(res.loss) - 1} iterations")
            if args.plot:
                stem = Path(args.plot)
                out = stem if len(runs) == 1 else stem.with_name(f"{stem.stem}-{label.split()[0]}mm{stem.suffix}")
                print(f"  -> {plot(res, obs, out, truth, f'{len(obs)} shapes, {label}')}")
    except (ValueError, RuntimeError) as e:
        print(f"error: {e}")
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
