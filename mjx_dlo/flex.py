"""MuJoCo 4's flex elasticity and ``discrete`` integrator in pure JAX, plus a static-equilibrium solver.

Everything here reads a :class:`FlexModel`, extracted by :mod:`mjx_dlo.scene` from the MjModel that MuJoCo
compiled (per-tetrahedron stiffness ``m.flex_stiffness``, rest geometry, masses, gravity, damping): no
material constant is rebuilt in Python. All functions are pure, float64, and ``jit`` / ``vmap`` / ``grad``-able.

Vertex layout (set by :mod:`mjx_dlo.scene`): vertices are ordered layer by layer along the bar's axis,
``n_per`` vertices per layer. Layer 0 is pinned (the clamp), the last layer is held by the gripper
(kinematic), the layers in between are free. Tetrahedra join only adjacent layers, so the Hessian restricted
to the free vertices is block-tridiagonal with ``n_free_layers`` blocks of size ``3 n_per``; the linear
solves below use a block-tridiagonal Cholesky factorisation instead of a dense one.

Equations (MuJoCo 4.0.1, measured against ``d.qfrc_spring`` / ``d.qfrc_damper`` / ``mj_step``):
for each tetrahedron with edges e = (0,1),(1,2),(2,0),(2,3),(0,3),(1,3), g_e = x_e0 - x_e1,
s_e = |g_e|^2 - L0_e^2, t = K s, and the elastic force on e0 is -t_e g_e (+t_e g_e on e1); energy 1/4 s^T K s.
Damping: Ldot_e = g_e.(v_e0 - v_e1)/L_e, s_d = beta (2 L_e Ldot_e - h Ldot_e^2), force -(K s_d)_e g_e.
``discrete``: (M + (h^2 + h beta) H) a = f - h H v; v+ = v + h a; x+ = x + h v+, with
H = sum_tets [2 G^T K G + sum_e max(t_e, 0) sigma_e sigma_e^T (x) I3] (positive semi-definite).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

jax.config.update("jax_enable_x64", True)

#: The 6 edges of a tetrahedron, in MuJoCo's order (local vertex pairs).
TET_EDGES = np.array([[0, 1], [1, 2], [2, 0], [2, 3], [0, 3], [1, 3]], dtype=np.int32)

# sigma_e sigma_e^T for the 6 edges: (6, 4, 4), +1 on (e0, e0), (e1, e1), -1 on the cross terms.
_SIGMA = np.zeros((6, 4), dtype=np.float64)
_SIGMA[np.arange(6), TET_EDGES[:, 0]] = 1.0
_SIGMA[np.arange(6), TET_EDGES[:, 1]] = -1.0
_SIGMA_OUTER = np.einsum("ep,eq->epq", _SIGMA, _SIGMA)
# The 3 edges at each tet vertex and the sign of the vertex in each: (4, 3) each.
_VERT_EDGES = np.array([np.flatnonzero(_SIGMA[:, p]) for p in range(4)])
_VERT_SIGN = np.take_along_axis(_SIGMA.T, _VERT_EDGES, axis=1)


@struct.dataclass
class FlexModel:
    """The compiled bar, as the JAX engine needs it. All arrays float64 unless stated.

    Attributes:
      x0: (nvert, 3) rest positions, m (layer-major order, see module docstring).
      tets: (ntet, 4) int32 vertex indices of each tetrahedron.
      stiffness: (ntet, 6, 6) symmetric per-tet edge stiffness K from ``m.flex_stiffness``, N/m^3.
      rest_sq: (ntet, 6) squared rest length of each tet edge, m^2.
      mass: (nvert,) vertex masses, kg.
      gravity: (3,) m/s^2.
      damping: () Rayleigh coefficient beta, s.
      timestep: () h of the ``discrete`` integrator, s.
      assembly: (4 n_per^2, 16 tets_per_pair) 0/1 matrix summing the (vertex, vertex) entries of the local
        Hessians of one layer pair's tets into the pair's (2 n_per) x (2 n_per) vertex blocks (the grid
        repeats the same tets between every two layers; tets are sorted by layer pair).
      n_layers, n_per: static layer count and vertices per layer.
    """

    x0: jax.Array
    tets: jax.Array
    stiffness: jax.Array
    rest_sq: jax.Array
    mass: jax.Array
    gravity: jax.Array
    damping: jax.Array
    timestep: jax.Array
    assembly: jax.Array
    n_layers: int = struct.field(pytree_node=False)
    n_per: int = struct.field(pytree_node=False)

    @property
    def n_free_layers(self) -> int:
        return self.n_layers - 2

    @property
    def block(self) -> int:
        """Size of one Hessian block: 3 coordinates x vertices per layer."""
        return 3 * self.n_per

    @property
    def free(self) -> slice:
        """Slice of the free vertices in the layer-major vertex order."""
        return slice(self.n_per, (self.n_layers - 1) * self.n_per)

    @property
    def held(self) -> slice:
        """Slice of the gripper-held (top layer) vertices."""
        return slice((self.n_layers - 1) * self.n_per, self.n_layers * self.n_per)


def pair_assembly(tets: np.ndarray, n_layers: int, n_per: int) -> np.ndarray:
    """The assembly matrix of :class:`FlexModel` for tets (ntet, 4) sorted by layer pair.

    Raises ValueError if a tet spans more than two layers or the layer pairs do not all hold the same
    tets (shifted by a layer): then the Hessian is not block-tridiagonal with a repeating pattern.
    """
    layer = tets // n_per
    lo = layer.min(axis=1)
    if np.any(layer.max(axis=1) - lo > 1) or np.any(np.diff(lo) < 0):
        raise ValueError("tetrahedra must join adjacent node layers only, sorted by layer pair")
    n_pairs = n_layers - 1
    if len(tets) % n_pairs:
        raise ValueError("every layer pair must hold the same number of tetrahedra")
    local = (tets - lo[:, None] * n_per).reshape(n_pairs, -1, 4)
    if np.any(local != local[:1]):
        raise ValueError("every layer pair must hold the same tetrahedra (a regular grid)")
    pattern = local[0]
    tpp = len(pattern)
    a = np.zeros((2 * n_per, 2 * n_per, tpp, 4, 4))
    for t in range(tpp):
        for p in range(4):
            for q in range(4):
                a[pattern[t, p], pattern[t, q], t, p, q] = 1.0
    return a.reshape(4 * n_per * n_per, tpp * 16)


# --------------------------------------------------------------------------- forces and energy


def _edges(fm: FlexModel, x: jax.Array) -> jax.Array:
    """Edge vectors g_e = x_e0 - x_e1 of every tet: (ntet, 6, 3), m."""
    xt = x[fm.tets]  # (ntet, 4, 3)
    return xt[:, TET_EDGES[:, 0]] - xt[:, TET_EDGES[:, 1]]


def _tension(fm: FlexModel, g: jax.Array) -> jax.Array:
    """t = K s per tet edge: (ntet, 6), N/m."""
    s = jnp.sum(g * g, axis=-1) - fm.rest_sq
    return jnp.einsum("tef,tf->te", fm.stiffness, s)


def _scatter_edges(fm: FlexModel, fe: jax.Array, nvert: int) -> jax.Array:
    """Vertex forces from per-edge forces fe (ntet, 6, 3) acting on e1 (and -fe on e0): (nvert, 3)."""
    ids = fm.tets[:, TET_EDGES]  # (ntet, 6, 2)
    out = jnp.zeros((nvert, 3), fe.dtype)
    out = out.at[ids[..., 0]].add(-fe)
    return out.at[ids[..., 1]].add(fe)


def elastic_force(fm: FlexModel, x: jax.Array) -> jax.Array:
    """Elastic force on every vertex, (nvert, 3) N; equals MuJoCo's ``d.qfrc_spring``."""
    g = _edges(fm, x)
    return _scatter_edges(fm, _tension(fm, g)[..., None] * g, x.shape[0])


def damping_force(fm: FlexModel, x: jax.Array, v: jax.Array) -> jax.Array:
    """Rayleigh damping force (nvert, 3) N at positions x (m), velocities v (m/s); equals ``d.qfrc_damper``."""
    g = _edges(fm, x)
    vt = v[fm.tets]
    dv = vt[:, TET_EDGES[:, 0]] - vt[:, TET_EDGES[:, 1]]
    length = jnp.sqrt(jnp.sum(g * g, axis=-1))
    ldot = jnp.sum(g * dv, axis=-1) / length
    sd = fm.damping * (2.0 * length * ldot - fm.timestep * ldot**2)
    td = jnp.einsum("tef,tf->te", fm.stiffness, sd)
    return _scatter_edges(fm, td[..., None] * g, x.shape[0])


def gravity_force(fm: FlexModel) -> jax.Array:
    """Weight of every vertex, (nvert, 3) N."""
    return fm.mass[:, None] * fm.gravity[None, :]


def energy(fm: FlexModel, x: jax.Array) -> jax.Array:
    """Potential energy (elastic 1/4 s^T K s plus gravity), J. Its negative gradient is the total force."""
    g = _edges(fm, x)
    s = jnp.sum(g * g, axis=-1) - fm.rest_sq
    elastic = 0.25 * jnp.einsum("te,tef,tf->", s, fm.stiffness, s)
    return elastic - jnp.sum(fm.mass[:, None] * fm.gravity[None, :] * x)


def _line_energy(fm: FlexModel, x: jax.Array, g: jax.Array, t: jax.Array, dx: jax.Array):
    """The energy along a line, E(x + a dx) - E(x) = a (c1 + a (c2 + a (c3 + a c4))), exactly.

    The strains are quadratic in a, so the elastic energy is a quartic (gravity adds to c1). The
    differences come without the cancellation of subtracting two energies, and one evaluation serves every
    trial step length. ``g``, ``t``: edges and tensions at x (:func:`_edges`, :func:`_tension`); dx (nvert, 3).
    Returns: (E(x), (4,) coefficients c1..c4), J and J/m^k.
    """
    dg = _edges(fm, dx)
    s0 = jnp.sum(g * g, axis=-1) - fm.rest_sq
    s1 = 2.0 * jnp.sum(g * dg, axis=-1)
    s2 = jnp.sum(dg * dg, axis=-1)
    k1 = jnp.einsum("tef,tf->te", fm.stiffness, s1)
    k2 = jnp.einsum("tef,tf->te", fm.stiffness, s2)
    weight = fm.mass[:, None] * fm.gravity[None, :]
    e0 = 0.25 * jnp.sum(s0 * t) - jnp.sum(weight * x)
    c1 = 0.5 * jnp.sum(s1 * t) - jnp.sum(weight * dx)
    c2 = 0.25 * jnp.sum(s1 * k1) + 0.5 * jnp.sum(s2 * t)
    c3 = 0.5 * jnp.sum(s1 * k2)
    c4 = 0.25 * jnp.sum(s2 * k2)
    return e0, jnp.stack([c1, c2, c3, c4])


# --------------------------------------------------------------------------- the matrix H


def _local_hessian(fm: FlexModel, x: jax.Array, compressive: jax.Array | float = 0.0) -> jax.Array:
    """Per-tet Hessian blocks, vertex pairs first: (ntet, 4, 4, 3, 3), N/m (entry [t, p, q, i, j]).

    ``compressive=0`` gives MuJoCo's H (Gauss-Newton plus the tensile part of the geometric term, positive
    semi-definite); ``compressive=1`` the exact Hessian of :func:`energy` (may be indefinite).
    The Gauss-Newton part 2 sum_ef sigma_e sigma_f^T K_ef g_e g_f^T is summed over the 3 edges at each
    vertex only (sigma is sparse), about twice as fast as the dense contraction.
    """
    g = _edges(fm, x)
    t = _tension(fm, g)
    k = fm.stiffness
    # z[t, p, f, i] = sum_{e at p} sigma_e[p] K_ef g_e,i
    z = sum(
        _VERT_SIGN[None, :, j, None, None] * k[:, _VERT_EDGES[:, j], :, None] * g[:, _VERT_EDGES[:, j], None, :]
        for j in range(3)
    )
    # gn[t, p, q, i, j] = 2 sum_{f at q} sigma_f[q] z[t, p, f, i] g_f,j
    gn = 2.0 * sum(
        _VERT_SIGN[None, None, :, j, None, None]
        * z[:, :, _VERT_EDGES[:, j], :, None]
        * g[:, None, _VERT_EDGES[:, j], None, :]
        for j in range(3)
    )
    tg = jnp.maximum(t, 0.0) + compressive * jnp.minimum(t, 0.0)
    geo = jnp.einsum("te,epq->tpq", tg, _SIGMA_OUTER)
    return gn + geo[..., None, None] * jnp.eye(3)


def hessian_blocks(
    fm: FlexModel, x: jax.Array, compressive: jax.Array | float = 0.0
) -> tuple[jax.Array, jax.Array]:
    """H restricted to the free vertices, as block-tridiagonal blocks (``compressive``: see _local_hessian).

    The local Hessians of each layer pair are summed into the pair's vertex blocks by one matrix
    product with the constant ``fm.assembly`` (no scatter), then overlapping pairs are added.

    Returns:
      diag: (n_free_layers, 3 n_per, 3 n_per) diagonal blocks, N/m.
      upper: (n_free_layers - 1, 3 n_per, 3 n_per) blocks H[k, k+1] (H[k+1, k] is their transpose).
    """
    n, nb, n_pairs = fm.n_per, fm.block, fm.n_layers - 1
    loc = _local_hessian(fm, x, compressive).reshape(n_pairs, -1, 9)
    pair = jnp.einsum("ac,kcm->kam", fm.assembly, loc)  # (pairs, (2n)^2, 9)
    pair = pair.reshape(n_pairs, 2 * n, 2 * n, 3, 3).transpose(0, 1, 3, 2, 4).reshape(n_pairs, 2 * nb, 2 * nb)
    return pair[:-1, nb:, nb:] + pair[1:, :nb, :nb], pair[1:-1, :nb, nb:]


def hessian_matvec(fm: FlexModel, x: jax.Array, u: jax.Array) -> jax.Array:
    """H u over all vertices (fixed ones included), without forming H: (nvert, 3)."""
    g = _edges(fm, x)
    t = _tension(fm, g)
    ut = u[fm.tets]
    du = ut[:, TET_EDGES[:, 0]] - ut[:, TET_EDGES[:, 1]]  # (ntet, 6, 3)
    y = 2.0 * jnp.einsum("tef,tf->te", fm.stiffness, jnp.sum(g * du, axis=-1))
    # sum_e y_e G_e^T  +  sum_e max(t_e, 0) sigma_e (sigma_e . u): both act on e0 with +, e1 with -.
    fe = y[..., None] * g + jnp.maximum(t, 0.0)[..., None] * du
    return -_scatter_edges(fm, fe, x.shape[0])


# --------------------------------------------------------------------------- block-tridiagonal solve


def block_cholesky(diag: jax.Array, upper: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Cholesky factor of a symmetric positive-definite block-tridiagonal matrix.

    Args:
      diag: (n, b, b) diagonal blocks; upper: (n-1, b, b) blocks A[k, k+1].
    Returns:
      (L, B): L (n, b, b) lower-triangular diagonal factors, B (n-1, b, b) sub-diagonal factors, with
      A = LL^T for L block-bidiagonal (L_k on the diagonal, B_k at (k+1, k)).
    """
    l0 = jnp.linalg.cholesky(diag[0])

    def body(l_prev, inputs):
        d, u = inputs
        # B = U^T L_prev^{-T}  <=>  L_prev B^T = U
        b = jax.scipy.linalg.solve_triangular(l_prev, u, lower=True).T
        l_next = jnp.linalg.cholesky(d - b @ b.T)
        return l_next, (l_next, b)

    _, (ls, bs) = jax.lax.scan(body, l0, (diag[1:], upper))
    return jnp.concatenate([l0[None], ls]), bs


def block_solve(factor: tuple[jax.Array, jax.Array], rhs: jax.Array) -> jax.Array:
    """Solve A z = rhs with A's factor from :func:`block_cholesky`; rhs (n, b) -> z (n, b)."""
    ls, bs = factor
    tri = jax.scipy.linalg.solve_triangular
    y0 = tri(ls[0], rhs[0], lower=True)

    def fwd(y_prev, inputs):
        l, b, r = inputs
        y = tri(l, r - b @ y_prev, lower=True)
        return y, y

    _, ys = jax.lax.scan(fwd, y0, (ls[1:], bs, rhs[1:]))
    ys = jnp.concatenate([y0[None], ys])
    z_last = tri(ls[-1], ys[-1], lower=True, trans=1)

    def bwd(z_next, inputs):
        l, b, y = inputs
        z = tri(l, y - b.T @ z_next, lower=True, trans=1)
        return z, z

    _, zs = jax.lax.scan(bwd, z_last, (ls[:-1], bs, ys[:-1]), reverse=True)
    return jnp.concatenate([zs, z_last[None]])


# --------------------------------------------------------------------------- dynamics


def step(fm: FlexModel, x: jax.Array, v: jax.Array, held_next: jax.Array) -> tuple[jax.Array, jax.Array]:
    """One step of MuJoCo's ``discrete`` integrator.

    The pinned layer stays put; the held layer moves to ``held_next`` during the step (its velocity for
    the step is (held_next - x_held) / h, as a gripper commanded to arrive there would have).

    Args:
      x, v: (nvert, 3) positions (m) and velocities (m/s).
      held_next: (n_per, 3) positions of the gripper-held vertices at the end of the step, m.
    Returns:
      (x, v) after one step of ``fm.timestep`` seconds.
    """
    h, beta = fm.timestep, fm.damping
    free, held = fm.free, fm.held
    v = v.at[held].set((held_next - x[held]) / h)
    v = v.at[: fm.n_per].set(0.0)
    force = elastic_force(fm, x) + damping_force(fm, x, v) + gravity_force(fm)
    rhs = (force - h * hessian_matvec(fm, x, v))[free]
    diag, upper = hessian_blocks(fm, x)
    c = h * h + h * beta
    m_free = jnp.repeat(fm.mass[free], 3).reshape(fm.n_free_layers, fm.block)
    diag = c * diag + jax.vmap(jnp.diag)(m_free)
    acc = block_solve(block_cholesky(diag, c * upper), rhs.reshape(fm.n_free_layers, fm.block))
    v_free = v[free] + h * acc.reshape(-1, 3)
    x = x.at[free].add(h * v_free).at[held].set(held_next)
    return x, v.at[free].set(v_free)


# --------------------------------------------------------------------------- statics

#: Largest vertex displacement one Newton step may take, m (a trust cap near buckling points).
MAX_STEP = 0.05
_ALPHAS = np.array([1.0, 3.0, 9.0])


def newton_step(
    fm: FlexModel, x: jax.Array, held: jax.Array, shift: jax.Array, chord: int = 1
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """One (Levenberg-Marquardt damped) Newton iteration toward static equilibrium.

    Factorises H + shift I, with H the exact Hessian of :func:`energy` (block-tridiagonal Cholesky), and
    takes 1 + ``chord`` steps with that one factor: each solves (H + shift I) dx = f_free at the current
    positions, caps the step at :data:`MAX_STEP`, and takes it (with a shift: or 3 or 9 times it, whichever
    is lowest) if it lowers the energy (Armijo), else stays put. Assembling and factorising H costs about
    three times a step, and a step with a slightly old factor does nearly as well as a fresh one, so the
    chord steps make an iteration cheaper per unit of progress.

    With ``shift = 0`` this is Newton's method (quadratic convergence). Past a buckling point the exact
    Hessian is indefinite and its factorisation fails; after a failed or rejected first step the caller
    retries with a larger shift (:func:`next_shift`), which shortens the step and steers it along the
    buckling mode.

    Args:
      x: (nvert, 3) positions, m.  held: (n_per, 3) held-layer positions, m.  shift: () N/m.
      chord: extra steps with the same factorisation (static).
    Returns:
      (x, step, failed): new positions (nvert, 3); the largest vertex displacement of the last step taken,
      m (inf when the first step was not taken: then ``failed`` is True).
    """
    free, nf, nb = fm.free, fm.n_free_layers, fm.block
    x = x.at[fm.held].set(held)
    diag, upper = hessian_blocks(fm, x, 1.0)
    factor = block_cholesky(diag + shift * jnp.eye(nb), upper)

    def one(x):
        g = _edges(fm, x)
        t = _tension(fm, g)
        f = (_scatter_edges(fm, t[..., None] * g, x.shape[0]) + gravity_force(fm))[free]
        dx = block_solve(factor, f.reshape(nf, nb)).reshape(-1, 3)
        dx = dx * jnp.minimum(1.0, MAX_STEP / (jnp.max(jnp.abs(dx)) + 1e-300))
        slope = jnp.sum(f * dx)  # -dE/dalpha at alpha = 0, > 0 for a descent direction
        dx = jnp.where(jnp.isfinite(slope), dx, 0.0)
        e0, coef = _line_energy(fm, x, g, t, jnp.zeros_like(x).at[free].set(dx))
        # Step lengths 1, 3, 9 (within MAX_STEP) while the Hessian is shifted: a shifted step walks along a
        # buckling mode (where the energy keeps falling), and the longer ones speed that walk up. Unshifted
        # (Newton) steps are taken as they are: near a minimum the energy differences between the three are
        # round-off, and picking a longer one would undo the convergence.
        alphas = jnp.minimum(_ALPHAS, MAX_STEP / (jnp.max(jnp.abs(dx)) + 1e-300))
        alphas = jnp.where(shift > 0, jnp.maximum(alphas, 1.0), 1.0)
        drop = alphas * (coef[0] + alphas * (coef[1] + alphas * (coef[2] + alphas * coef[3])))
        ok = drop <= -1e-4 * alphas * slope + 1e-13 * (1.0 + jnp.abs(e0))
        best = jnp.argmin(jnp.where(ok, drop, jnp.inf))
        failed = ~(jnp.isfinite(slope) & (slope > 0) & jnp.any(ok))
        dx = alphas[best] * dx
        step = jnp.where(failed, jnp.inf, jnp.max(jnp.abs(dx)))
        return jnp.where(failed, x, x.at[free].add(dx)), step, failed

    x, step, failed = one(x)
    for _ in range(chord):
        x2, step2, failed2 = one(x)
        keep = failed | failed2  # a rejected chord step leaves the first step's result
        x = jnp.where(keep, x, x2)
        step = jnp.where(keep, step, step2)
    return x, step, failed


def next_shift(shift: jax.Array, failed: jax.Array, failed_before: jax.Array) -> jax.Array:
    """Hessian shift (N/m) for the next Newton iteration.

    x4 (at least 10) after a failed factorisation; kept after the first success that follows a failure;
    quartered after further successes (0 below 1e-2). This stays within a small factor above the magnitude
    of the most negative curvature, where steps along the buckling mode are largest.
    """
    grown = jnp.maximum(4.0 * shift, 10.0)
    shrunk = jnp.where(shift < 1e-2, 0.0, 0.25 * shift)
    return jnp.where(failed, grown, jnp.where(failed_before, shift, shrunk))


@struct.dataclass
class SolveInfo:
    """Convergence report of :func:`solve_static`.

    Attributes:
      iterations: () int32 Newton iterations used.
      residual: () largest net force on a free vertex at the returned state, N.
      step: () largest vertex displacement of the last Newton step, m.
      converged: () bool, the displacement tolerance was met within the iteration budget.
    """

    iterations: jax.Array
    residual: jax.Array
    step: jax.Array
    converged: jax.Array


def residual_force(fm: FlexModel, x: jax.Array) -> jax.Array:
    """Largest net (elastic + gravity) force on a free vertex, N: zero at static equilibrium."""
    return jnp.max(jnp.abs((elastic_force(fm, x) + gravity_force(fm))[fm.free]))


def solve_static(
    fm: FlexModel,
    x: jax.Array,
    held: jax.Array,
    *,
    xtol: float = 1e-8,
    max_iter: int = 50,
) -> tuple[jax.Array, SolveInfo]:
    """Static equilibrium of the bar with the held layer at ``held``, by :func:`newton_step` iterations.

    Warm-started at ``x`` (the previous equilibrium: the branch it is on decides which way a compressed
    bar buckles).

    Args:
      x: (nvert, 3) starting positions, m.  held: (n_per, 3) gripper-held vertex positions, m.
      xtol: stop when the largest vertex displacement of a Newton step is below this, m.
      max_iter: iteration budget (the loop is a ``while_loop``; under ``vmap`` it runs until all converge).
    Returns:
      (x, info): the equilibrium positions (nvert, 3) and a :class:`SolveInfo`.
    """
    x = x.at[: fm.n_per].set(fm.x0[: fm.n_per])

    def body(carry):
        x, it, _, shift, failed_before = carry
        x, step, failed = newton_step(fm, x, held, shift)
        return x, it + 1, step, next_shift(shift, failed, failed_before), failed

    def not_done(carry):
        _, it, step, _, _ = carry
        return (step > xtol) & (it < max_iter)

    inf, zero, no = jnp.asarray(jnp.inf, x.dtype), jnp.zeros((), x.dtype), jnp.zeros((), bool)
    init = (x.at[fm.held].set(held), jnp.int32(0), inf, zero, no)
    x, it, step, _, _ = jax.lax.while_loop(not_done, body, init)
    return x, SolveInfo(iterations=it, residual=residual_force(fm, x), step=step, converged=step <= xtol)
