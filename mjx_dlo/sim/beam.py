"""The bar against beam theory: its axial and lateral stiffness and its buckling onset, measured on the JAX engine.

The bar is clamped at its bottom layer and held rigidly at its top layer (the gripper), with gravity off, so the
closed forms of a clamped-guided beam of length L, square section of side b (A = b^2, I = b^4 / 12) and Young's
modulus E apply:

- axial stiffness E A / L (top pushed down, no turn);
- lateral stiffness 12 E I / L^3 (top moved sideways, no turn; Euler-Bernoulli, shear neglected: about 0.7 %
  for this bar's slenderness);
- buckling under a straight push: Euler's load of the clamped-clamped column, P = 4 pi^2 E I / L^2, reached after
  a shortening of P L / (E A).

Measured: the stiffnesses from central differences of the gripper's force (+-1 mm), and the buckling onset as the
push at which the straight equilibrium stops being stable, i.e. the smallest eigenvalue of the potential's
Hessian over the free vertices crosses zero (the push advances in steps, each warm-started from the last, and
the crossing is interpolated linearly).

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

from mjx_dlo.sim import flex, scene, statics
from mjx_dlo.sim.scene import SceneModel

#: The mesh ladder of ``python -m mjx_dlo.sim.beam``: (section nodes, layers), each step halving the element size.
LADDER = ((2, 17), (3, 33), (4, 65))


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


# jitted with the bar as an argument: one program per mesh, shared by every measurement on it
@jax.jit
def _solve(fm: flex.FlexModel, x: jax.Array, held: jax.Array) -> jax.Array:
    return statics.solve_static(fm, x, held, xtol=1e-11, max_iter=100)[0]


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


def stiffness(model: SceneModel, move: float = 1e-3) -> dict[str, float]:
    """Axial and lateral stiffness (N/m) of the weightless bar: central differences of the gripper's force over
    +-``move`` m of the held top layer (no turn)."""
    fm = _weightless(model)
    held = fm.x0[fm.held]
    out = {}
    for name, axis in (("axial", 2), ("lateral", 0)):
        f = []
        for sign in (1.0, -1.0):
            x = _solve(fm, fm.x0, held.at[:, axis].add(sign * move))
            f.append(float(_grip(fm, x)[axis]))
        out[name] = (f[0] - f[1]) / (2.0 * move)
    return out


def buckling_onset(model: SceneModel, step: float = 1e-3, limit: float = 0.08) -> dict[str, float]:
    """The straight push at which the weightless bar's straight equilibrium turns unstable.

    Returns ``drop`` (m), ``load`` (N, the gripper's push there) and ``lowest_at_rest`` (the smallest Hessian
    eigenvalue of the bar at rest, N/m). NaN when it is still stable after ``limit`` m."""
    fm = _weightless(model)
    held = fm.x0[fm.held]
    x, prev = fm.x0, None
    rest = float(_lowest(fm, fm.x0))
    for k in range(int(round(limit / step)) + 1):
        drop = k * step
        x = _solve(fm, x, held.at[:, 2].add(-drop))
        lam, load = float(_lowest(fm, x)), -float(_grip(fm, x)[2])
        if lam <= 0.0 and prev is not None:
            w = prev[1] / (prev[1] - lam)
            return {"drop": prev[0] + w * (drop - prev[0]), "load": prev[2] + w * (load - prev[2]),
                    "lowest_at_rest": rest}
        prev = (drop, lam, load)
    return {"drop": float("nan"), "load": float("nan"), "lowest_at_rest": rest}


def ladder_table(meshes=LADDER, onset: bool = True) -> list[dict]:
    """One row per mesh: stiffness and buckling onset against theory (ratios), and the seconds it took."""
    rows = []
    for sec, layers in meshes:
        t0 = time.perf_counter()
        model = scene.load(section_nodes=sec, layers=layers)
        th = theory(model)
        k = stiffness(model)
        row = {"mesh": f"{sec}x{sec}x{layers}", "vertices": int(model.flex.x0.shape[0]),
               "axial / EA/L": k["axial"] / th.axial, "lateral / 12EI/L^3": k["lateral"] / th.lateral}
        if onset:
            b = buckling_onset(model)
            row.update({"onset drop mm": 1e3 * b["drop"], "onset load / Euler": b["load"] / th.euler_load})
        row["seconds"] = time.perf_counter() - t0
        rows.append(row)
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m mjx_dlo.sim.beam", description=__doc__.split("\n\n")[0])
    ap.add_argument("--meshes", nargs="+", default=[f"{s}x{n}" for s, n in LADDER], metavar="SxL",
                    help="section nodes x layers, e.g. 2x17 3x33 (default the ladder)")
    ap.add_argument("--no-onset", action="store_true", help="stiffness only (the onset needs dense Hessians)")
    args = ap.parse_args(argv)
    try:
        meshes = [tuple(int(v) for v in m.lower().split("x")) for m in args.meshes]
        if any(len(m) != 2 for m in meshes):
            raise ValueError
    except ValueError:
        ap.error(f"meshes are SECTIONxLAYERS, e.g. 3x33; got {' '.join(args.meshes)}")
    m = scene.load()
    th = theory(m)
    print(f"theory (L = {th.length:.3f} m, b = {th.width:.3f} m, E = {th.young:.3g} Pa): EA/L = {th.axial:.1f} N/m, "
          f"12EI/L^3 = {th.lateral:.2f} N/m, Euler load {th.euler_load:.1f} N after {1e3 * th.euler_drop:.2f} mm",
          flush=True)
    for row in ladder_table(meshes, onset=not args.no_onset):
        print("  ".join(f"{k} {v:.3f}" if isinstance(v, float) else f"{k} {v}" for k, v in row.items()), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
