"""The bar against beam theory: its axial and lateral stiffness and its buckling onset, measured on the JAX engine.

The bar is clamped at its bottom layer and held rigidly at its top layer (the gripper), with gravity off, so the
closed forms of a clamped-guided beam of length L, square section of side b (A = b^2, I = b^4 / 12) and Young's
modulus E apply:

- axial stiffness E A / L (top pushed down, no turn);
- lateral stiffness 12 E I / L^3 (top moved sideways, no turn; Euler-Bernoulli, shear neglected: about 0.7 %
  for this bar's slenderness);
- buckling under a straight push: Euler's load of the clamped-clamped column, P = 4 pi^2 E I / L^2, reached after
  a shortening of P L / (E A).

Measured: the stiffnesses as the derivative of the gripper's force at rest (the implicit function theorem: one
factorisation of the potential's Hessian over the free vertices), and the buckling onset in two ways. The
linearised one (:func:`linear_buckling`, as Euler's load is) is the push d at which K_0 + G d, the Hessian at rest
plus its derivative along the push, stops being positive definite (its block Cholesky factorisation fails; d
bisected). The followed one (:func:`buckling_onset`) is the push at which the straight equilibrium stops being
stable: the push advances in steps, each warm-started from the last, and the crossing is bisected.

Linear tetrahedra one element thick lock in bending: the paper's mesh (2 x 2 x 17 nodes) is several times too
stiff against bending and buckling while its axial stiffness is right. ``python -m mjx_dlo.sim.beam`` prints the
table over a ladder of meshes.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np

from mjx_dlo.sim import flex, implicit, robot, scene, statics
from mjx_dlo.sim.scene import SceneModel
from mjx_dlo.sim.transforms import rot_x, rot_y

#: The mesh ladder of ``python -m mjx_dlo.sim.beam`` (``NxL`` or names of :data:`mjx_dlo.sim.scene.MESHES`): the
#: section split into 1, 2, 3 and 5 elements, the layer spacing halved at each step, then the converged bar.
LADDER = ("2x17", "3x33", "4x65", "6x129", "converged")

#: The TCP poses at which :func:`settled_features` compares the meshes: (dx, dy, dz) m from home and turns (rad)
#: about the TCP's x and y axes. They bend the bar without pushing it, so that every mesh stays on the one
#: branch (a push past the onset buckles each mesh its own way).
POSES = ((0.10, 0.0, 0.0, 0.0, 0.0), (0.0, 0.10, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.5, 0.0),
         (-0.10, 0.0, 0.0, 0.0, 0.5))


@dataclasses.dataclass(frozen=True)
class Theory:
    """Closed forms for a bar of ``length`` L m, square ``width`` b m and Young's modulus ``young`` E Pa."""

    length: float
    width: float
    young: float

    @property
    def area(self) -> float:
        return self.width**2

    @property
    def inertia(self) -> float:
        """Second moment of area, m^4."""
        return self.width**4 / 12.0

    @property
    def axial(self) -> float:
        """E A / L, N/m."""
        return self.young * self.area / self.length

    @property
    def lateral(self) -> float:
        """12 E I / L^3 of the clamped-guided beam, N/m."""
        return 12.0 * self.young * self.inertia / self.length**3

    @property
    def euler_load(self) -> float:
        """4 pi^2 E I / L^2 of the clamped-clamped column, N."""
        return 4.0 * np.pi**2 * self.young * self.inertia / self.length**2

    @property
    def euler_drop(self) -> float:
        """The shortening at Euler's load, P L / (E A), m."""
        return self.euler_load / self.axial


def theory(model: SceneModel) -> Theory:
    """The closed forms for ``model``'s bar (its length is the distance between the clamped and held layers)."""
    x0 = np.asarray(model.flex.x0)
    return Theory(length=float(x0[:, 2].max() - x0[:, 2].min()), width=model.params.width, young=model.params.young)


def _weightless(model: SceneModel) -> flex.FlexModel:
    return model.flex.replace(gravity=jnp.zeros(3))


# statics.solve_static is compiled with the bar as an argument: one program per mesh and iteration budget,
# shared by every measurement on it
def _solve(fm: flex.FlexModel, x: jax.Array, held: jax.Array) -> jax.Array:
    """The equilibrium to 1e-11 m."""
    return statics.solve_static(fm, x, held, xtol=1e-11, max_iter=100)[0]


def _settle(fm: flex.FlexModel, x: jax.Array, held: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The equilibrium (to 1e-9 m) and whether it converged."""
    y, info = statics.solve_static(fm, x, held, xtol=1e-9, max_iter=400)
    return y, info.converged


@jax.jit
def _grip(fm: flex.FlexModel, x: jax.Array) -> jax.Array:
    """The force (3,) N the gripper applies to hold the top layer: minus the bar's force on it."""
    return jnp.sum(jax.grad(lambda y: flex.energy(fm, y))(x)[fm.held], axis=0)


@jax.jit
def _lowest(fm: flex.FlexModel, x: jax.Array) -> jax.Array:
    """The smallest eigenvalue of the potential's Hessian over the free vertices, N/m."""

    def e(xf):
        return flex.energy(fm, x.at[fm.free].set(xf.reshape(-1, 3)))

    return jnp.linalg.eigvalsh(jax.hessian(e)(x[fm.free].reshape(-1)))[0]


def carried(fm: flex.FlexModel, x: jax.Array, pose_a, pose_b) -> jax.Array:
    """``x`` (nvert, 3) m with each vertex moved by the gripper's rigid motion from ``pose_a`` to ``pose_b`` (each a
    TCP position (3,) m and rotation (3, 3)), weighted from 0 at the clamp to 1 at the top layer: the start of a
    static solve after that move."""
    (pa, ra), (pb, rb) = pose_a, pose_b
    moved = jnp.asarray(pb) + (x - jnp.asarray(pa)) @ jnp.asarray(rb @ ra.T).T
    weight = np.linspace(0.0, 1.0, fm.n_layers)[fm.vertex_layer][:, None]
    return x + weight * (moved - x)


def settled_features(model: SceneModel, poses=POSES, increments: int = 1) -> np.ndarray:
    """(len(poses), 4, 3) feature points, m, of the bar under gravity settled (to 1e-9 m) with its TCP at each of
    ``poses`` (:data:`POSES`), the move from home split into ``increments`` static solves. Each solve starts from
    the last equilibrium carried along with the gripper's move, weighted from 0 at the clamp to 1 at the top
    (:func:`carried`): moving the held layer alone would shear the top layer's thin elements inside out, and on
    fine meshes Newton's method then settles into a folded equilibrium of much higher energy."""
    fm = model.flex
    tcp, rot = (np.asarray(a) for a in robot.tcp_pose(model.arm, model.home_q))
    out = []
    for dx, dy, dz, ax, ay in poses:
        x, pose = fm.x0, (tcp, rot)
        for k in range(1, increments + 1):
            f = k / increments
            nxt = (tcp + f * np.array([dx, dy, dz]), rot @ np.asarray(rot_x(f * ax)) @ np.asarray(rot_y(f * ay)))
            x, ok = _settle(fm, carried(fm, x, pose, nxt), scene.held_positions(model, *map(jnp.asarray, nxt)))
            pose = nxt
            if not bool(ok):
                raise RuntimeError(f"the {model.params.section_nodes}x{model.params.layers} bar found no equilibrium "
                                   f"at pose {(dx, dy, dz, ax, ay)} (step {k} of {increments})")
        out.append(np.asarray(scene.feature_points(model, x)))
    return np.stack(out)


#: The TCP drops of :func:`straight_drop`, m (REFERENCE.md's measurements of the authors' PyBullet bar).
DROPS = (0.0, 0.01, 0.02, 0.03)


def straight_drop(model: SceneModel, drops=DROPS, step: float = 0.005) -> np.ndarray:
    """(len(drops), 4, 3) feature points, m, of the bar under gravity settled (to 1e-9 m) with the TCP lowered
    straight down from home, pointing down, by each of ``drops`` (m, multiples of ``step``), in static solves
    ``step`` m apart, each started from the last carried along (:func:`carried`; the branch a slow drop follows)."""
    fm = model.flex
    tcp, rot = (np.asarray(a) for a in robot.tcp_pose(model.arm, model.home_q))
    x, out = fm.x0, []
    n = int(round(max(drops) / step))
    for k in range(n + 1):
        at, before = tcp - np.array([0.0, 0.0, k * step]), tcp - np.array([0.0, 0.0, max(k - 1, 0) * step])
        x = carried(fm, x, (before, rot), (at, rot))
        x, ok = _settle(fm, x, scene.held_positions(model, jnp.asarray(at), rot))
        if not bool(ok):
            raise RuntimeError(f"no equilibrium at a {1e3 * k * step:.0f} mm drop")
        if any(abs(k * step - d) < 1e-9 for d in drops):
            out.append(np.asarray(scene.feature_points(model, x)))
    return np.stack(out)


def stiffness(model: SceneModel) -> dict[str, float]:
    """Axial and lateral stiffness (N/m) of the weightless bar at rest: the derivative of the gripper's force along
    a rigid translation of the held top layer (no turn) along the axis and sideways, along x (:func:`_at_rest`).
    ``tests/test_beam.py`` checks it against central differences of settled bars."""
    return _stiffness(_at_rest(_weightless(model)))


def _stiffness(rest: dict) -> dict[str, float]:
    """:func:`stiffness` from :func:`_at_rest`'s ``rest``."""
    k = np.asarray(rest["grip"])
    return {"axial": float(k[0, 2]), "lateral": float(k[1, 0])}


def _stable(fm: flex.FlexModel, x: jax.Array) -> bool:
    """Whether the potential's Hessian over the free vertices is positive definite at ``x``: its block Cholesky
    factorisation succeeds (:func:`_definite`). A factorisation, not a dense eigen-decomposition, so it costs
    what a Newton step does on any mesh."""
    return bool(_definite(*_blocks(fm, x)))


def buckling_onset(model: SceneModel, step: float = 1e-3, limit: float = 0.08, tol: float = 1e-4,
                   rest_eigenvalue: bool = True) -> dict[str, float]:
    """The straight push at which the weightless bar's straight equilibrium turns unstable.

    The push advances by ``step`` m (each solve warm-started from the last) until the Hessian over the free
    vertices stops being positive definite (:func:`_stable`), then the crossing is bisected to ``tol`` m.

    Returns ``drop`` (m), ``load`` (N, the gripper's push there) and ``lowest_at_rest`` (the smallest Hessian
    eigenvalue of the bar at rest, N/m, from a dense eigen-decomposition; NaN unless ``rest_eigenvalue``). NaN
    drop and load when it is still stable after ``limit`` m."""
    fm = _weightless(model)
    held = fm.x0[fm.held]
    rest = float(_lowest(fm, fm.x0)) if rest_eigenvalue else float("nan")

    def solve(x, drop):
        return _solve(fm, x, held.at[:, 2].add(-drop))

    x, lo = fm.x0, 0.0
    hi = None
    for k in range(1, int(round(limit / step)) + 1):
        y = solve(x, k * step)
        if not _stable(fm, y):
            hi = k * step
            break
        x, lo = y, k * step
    if hi is None:
        return {"drop": float("nan"), "load": float("nan"), "lowest_at_rest": rest}
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        y = solve(x, mid)
        if _stable(fm, y):
            x, lo = y, mid
        else:
            hi = mid
    return {"drop": 0.5 * (lo + hi), "load": -float(_grip(fm, x)[2]), "lowest_at_rest": rest}


@jax.jit
def _blocks(fm: flex.FlexModel, x: jax.Array) -> tuple[jax.Array, jax.Array]:
    return flex.hessian_blocks(fm, x, 1.0)


@jax.jit
def _definite(diag: jax.Array, upper: jax.Array) -> jax.Array:
    inv, ms = flex.block_cholesky(diag, upper)
    return jnp.all(jnp.isfinite(inv)) & jnp.all(jnp.isfinite(ms))


@jax.jit
def _at_rest(fm: flex.FlexModel) -> dict[str, jax.Array]:
    """The weightless bar's linear response at rest:

    - ``grip`` (2, 3) N/m: the derivative of the gripper's force along a rigid translation of the held vertices
      along z, then x, the bar following as its equilibrium does (:func:`mjx_dlo.sim.implicit.at_equilibrium`:
      one block Cholesky factorisation of K_0, its Hessian over the free vertices, and a block solve each);
    - ``k0`` and ``g``: K_0's blocks and those of G, K's derivative per metre of straight push along that
      equilibrium tangent (forward mode through :func:`mjx_dlo.sim.flex.hessian_blocks`).
    """
    x, held = fm.x0, fm.x0[fm.held]

    def tangent(direction):  # the equilibrium's change per metre of held translation along ``direction`` (3,)
        shift = jnp.broadcast_to(direction, held.shape)
        t = jax.jvp(lambda h: implicit.at_equilibrium(fm, x, h), (held,), (shift,))[1]
        return t, jax.jvp(lambda y: _grip(fm, y), (x,), (t,))[1]

    t, grip = jax.vmap(tangent)(jnp.eye(3)[jnp.array([2, 0])])
    k0, g = jax.jvp(lambda y: flex.hessian_blocks(fm, y, 1.0), (x,), (-t[0],))
    return {"grip": grip, "k0": k0, "g": g}


def linear_buckling(model: SceneModel, limit: float = 0.08, tol: float = 1e-5) -> dict:
    """The linearised buckling onset of the weightless bar under a straight push (as Euler's load is).

    K_0 is the Hessian over the free vertices at rest and G its derivative per metre of push along the
    equilibrium's tangent (:func:`_at_rest`); the onset is the smallest push d with K_0 + G d not positive
    definite (its block Cholesky factorisation fails), bisected to ``tol`` m. Unlike :func:`buckling_onset`
    it follows no equilibrium path, so it also sees the bifurcation of meshes whose tetrahedra are not
    symmetric about the axis (their pushed bar bends from the start and never crosses an instability).

    Returns ``drop`` (m) and ``load`` (N: the axial stiffness at rest, :func:`stiffness`, times ``drop``); NaN
    when K_0 + G d is still positive definite at ``limit`` m."""
    return _onset(_at_rest(_weightless(model)), limit, tol)


def _onset(rest: dict, limit: float, tol: float) -> dict[str, float]:
    """:func:`linear_buckling` from :func:`_at_rest`'s ``rest``."""
    (d0, u0), (dg, ug) = rest["k0"], rest["g"]

    def definite(drop):
        return bool(_definite(d0 + drop * dg, u0 + drop * ug))

    if definite(limit):
        return {"drop": float("nan"), "load": float("nan")}
    lo, hi = 0.0, limit
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if definite(mid) else (lo, mid)
    drop = 0.5 * (lo + hi)
    return {"drop": drop, "load": float(rest["grip"][0, 2]) * drop}


def measure(model: SceneModel, onset: bool = True, limit: float = 0.08, tol: float = 1e-5) -> dict[str, float]:
    """``model``'s bar against :func:`theory`: its :func:`stiffness` (ratios ``axial / EA/L`` and ``lateral /
    12EI/L^3``) and, if ``onset``, its :func:`linear_buckling` (``onset drop mm``, ``onset load / Euler``;
    ``limit`` and ``tol`` m as there), from one factorisation at rest (:func:`_at_rest`)."""
    th, rest = theory(model), _at_rest(_weightless(model))
    k = _stiffness(rest)
    row = {"axial / EA/L": k["axial"] / th.axial, "lateral / 12EI/L^3": k["lateral"] / th.lateral}
    if onset:
        b = _onset(rest, limit, tol)
        row.update({"onset drop mm": 1e3 * b["drop"], "onset load / Euler": b["load"] / th.euler_load})
    return row


def mesh_label(model: SceneModel) -> str:
    """``NxNxL`` of the model's bar (section nodes, layers), `` + end centres`` for the authors' mesh."""
    p = model.params
    return f"{p.section_nodes}x{p.section_nodes}x{p.layers}" + (" + end centres" if p.end_centres else "")


def ladder_table(meshes=LADDER, onset: bool = True, features: bool = False, progress=None) -> list[dict]:
    """One row per mesh: stiffness and buckling onset against theory (ratios), the largest distance of its
    :func:`settled_features` from the last mesh's (mm), and the seconds it took. ``progress(row)`` is called
    as each row is done (without the feature distance, known only at the end)."""
    rows, shapes = [], []
    for mesh in meshes:
        t0 = time.perf_counter()
        model = scene.load(mesh=mesh)
        row = {"mesh": mesh_label(model), "vertices": int(model.flex.x0.shape[0]), **measure(model, onset)}
        if features:
            shapes.append(settled_features(model))
        row["seconds"] = time.perf_counter() - t0
        rows.append(row)
        if progress is not None:
            progress(row)
    if features:
        for row, f in zip(rows, shapes, strict=True):
            row[f"features vs {rows[-1]['mesh']} mm"] = 1e3 * float(np.max(np.linalg.norm(f - shapes[-1], axis=-1)))
    return rows


def convergence_plot(rows: list[dict], path) -> None:
    """Log-log plot of each mesh's distance from beam theory (lateral stiffness, linearised buckling load; a hollow
    marker where the mesh is below theory) against the elements across the section, with second-order
    convergence from the coarsest mesh and the 5 % / 10 % targets; ``rows`` from :func:`ladder_table`."""
    from matplotlib.figure import Figure

    across = np.array([int(r["mesh"].split("x")[0]) - 1 for r in rows], float)
    fig = Figure(figsize=(5.5, 3.8))
    ax = fig.subplots()
    n = np.linspace(1.0, across.max() + 1.0, 50)
    for key, label, target in (("lateral / 12EI/L^3", "lateral stiffness / 12 EI/L^3 - 1", 0.05),
                               ("onset load / Euler", "buckling load / Euler - 1", 0.10)):
        if key not in rows[0]:
            continue
        excess = np.array([r[key] for r in rows]) - 1.0
        (line,) = ax.loglog(across, np.abs(excess), "-", label=label)
        colour = line.get_color()
        below = excess < 0
        ax.loglog(across[~below], excess[~below], "o", color=colour)
        ax.loglog(across[below], -excess[below], "o", mfc="none", color=colour)
        ax.loglog(n, abs(excess[0]) * (across[0] / n) ** 2, ":", color=colour, lw=1)
        ax.axhline(target, color=colour, lw=0.8, ls="--")
    ax.set_xlabel("linear tetrahedra across the section (layers refined too)")
    ax.set_ylabel("|mesh / beam theory - 1|")
    ax.set_title("The bar against beam theory\n(dotted: second order from the coarsest mesh; hollow: below theory)",
                 fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def markdown(rows: list[dict]) -> str:
    """:func:`ladder_table`'s rows as a markdown table."""
    keys = [k for k in rows[0] if k != "seconds"]
    lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    for r in rows:
        lines.append("| " + " | ".join(f"{r[k]:.3f}" if isinstance(r[k], float) else f"{r[k]:,}"
                                        if isinstance(r[k], int) else str(r[k]) for k in keys) + " |")
    return "\n".join(lines)


def drop_table(meshes) -> list[dict]:
    """One row per mesh and attachment (:data:`mjx_dlo.sim.scene.ATTACHMENTS`; the authors' where the mesh has a top
    centre node): the feature points' largest displacement along x (signed, mm) from the bar settled at home, at
    each of :data:`DROPS` (:func:`straight_drop`)."""
    rows = []
    for mesh in meshes:
        for attachment in scene.ATTACHMENTS:
            try:
                model = scene.load(mesh=mesh, attachment=attachment)
            except ValueError:  # the authors' grasp holds the top centre node: this mesh has none
                continue
            x = straight_drop(model)[..., 0]
            dx = x[1:] - x[0]
            row = {"mesh": mesh_label(model), "attachment": attachment}
            for d, v in zip(DROPS[1:], dx, strict=True):
                row[f"x at {1e3 * d:.0f} mm drop, mm"] = 1e3 * float(v[np.argmax(np.abs(v))])
            rows.append(row)
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m mjx_dlo.sim.beam", description=__doc__.split("\n\n")[0])
    ap.add_argument("--meshes", nargs="+", default=list(LADDER), metavar="MESH",
                    help="section nodes x layers (e.g. 2x17 3x33) or mesh names (paper, fine); default the ladder")
    ap.add_argument("--no-onset", action="store_true", help="no buckling onset")
    ap.add_argument("--features", action="store_true",
                    help="also the feature points at the poses of beam.POSES against the last mesh's")
    ap.add_argument("--plot", metavar="PNG", help="write the convergence plot (convergence_plot) here")
    ap.add_argument("--drop", action="store_true",
                    help="instead: each mesh's bow along x under a straight TCP drop (beam.DROPS), held by its top "
                         "layer and by the authors' grasp (drop_table)")
    args = ap.parse_args(argv)
    for m in args.meshes:
        try:
            scene.SceneParams(**scene.mesh_overrides(m)).resolved()
        except ValueError as e:
            ap.error(str(e))
    meshes = args.meshes
    if args.drop:
        print(markdown(drop_table(meshes)))
        return 0
    m = scene.load()
    th = theory(m)
    print(f"theory (L = {th.length:.3f} m, b = {th.width:.3f} m, E = {th.young:.3g} Pa): EA/L = {th.axial:.1f} N/m, "
          f"12EI/L^3 = {th.lateral:.2f} N/m, Euler load {th.euler_load:.1f} N after {1e3 * th.euler_drop:.2f} mm",
          flush=True)
    def show(row):
        print("  ".join(f"{k} {v:.3f}" if isinstance(v, float) else f"{k} {v}" for k, v in row.items()), flush=True)

    rows = ladder_table(meshes, onset=not args.no_onset, features=args.features, progress=show)
    print("\n" + markdown(rows))
    if args.plot:
        convergence_plot(rows, args.plot)
        print(f"plot: {args.plot}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
