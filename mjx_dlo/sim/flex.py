"""MuJoCo 4's flex elasticity and ``discrete`` integrator in pure JAX (the static solve: :mod:`mjx_dlo.sim.statics`).

Everything here reads a :class:`FlexModel`, extracted by :mod:`mjx_dlo.sim.scene` from the MjModel that MuJoCo
compiled (per-tetrahedron stiffness ``m.flex_stiffness``, rest geometry, masses, gravity, damping): no
material constant is rebuilt in Python. All functions are pure, float64, and ``jit`` / ``vmap`` / ``grad``-able.

Vertex layout (set by :mod:`mjx_dlo.sim.scene`): vertices are ordered layer by layer along the bar's axis,
``n_per`` vertices per layer, then any vertices outside the layers (the centre nodes of the authors' end
faces), which are pinned or held. Layer 0 is pinned (the clamp) and the gripper holds the vertices
``held_ids``: the whole top layer, or part of it (then the top layer is a block of its own, its held vertices'
rows of H the identity and their forces zero: :attr:`FlexModel.masked`). Tetrahedra join only adjacent
layers, so the Hessian restricted to the free layers is block-tridiagonal with ``n_free_layers`` blocks of
size ``3 n_per``; the linear solves below use a block-tridiagonal Cholesky factorisation instead of a dense
one.

Equations (MuJoCo 4.0.1, measured against ``d.qfrc_spring`` / ``d.qfrc_damper`` / ``mj_step``):
for each tetrahedron with edges e = (0,1),(1,2),(2,0),(2,3),(0,3),(1,3), g_e = x_e0 - x_e1,
s_e = |g_e|^2 - L0_e^2, t = K s, and the elastic force on e0 is -t_e g_e (+t_e g_e on e1); energy 1/4 s^T K s.
As s depends on the edge alone, the code sums K over the tets sharing an edge (C per layer pair, see
:func:`pair_topology`) and works on each pair's distinct edges.
Damping: Ldot_e = g_e.(v_e0 - v_e1)/L_e, s_d = beta (2 L_e Ldot_e - h Ldot_e^2), force -(K s_d)_e g_e.
``discrete``: (M + (h^2 + h beta) H) a = f - h H v; v+ = v + h a; x+ = x + h v+, with
H = sum_tets [2 G^T K G + sum_e max(t_e, 0) sigma_e sigma_e^T (x) I3] (positive semi-definite).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

#: The 6 edges of a tetrahedron, in MuJoCo's order (local vertex pairs).
TET_EDGES = np.array([[0, 1], [1, 2], [2, 0], [2, 3], [0, 3], [1, 3]], dtype=np.int32)

#: sigma_e of the 6 tet edges over the tet's 4 vertices (+1 at e0, -1 at e1): (6, 4).
TET_INCIDENCE = np.zeros((6, 4))
TET_INCIDENCE[np.arange(6), TET_EDGES[:, 0]] = 1.0
TET_INCIDENCE[np.arange(6), TET_EDGES[:, 1]] = -1.0

#: The most vertices per layer for which :func:`mjx_dlo.sim.scene.load` builds the layer-pair edge fields (a
#: 4 x 4 section). Their kernels are unrolled over the pair's distinct edges and the Hessian's factor over a
#: block's rows, which is fastest for small blocks but compiles for minutes beyond; larger sections work tet by
#: tet (:attr:`FlexModel.tetwise`) with library factorisations.
PAIR_MAX_PER = 16

#: The largest Hessian block (3 n_per) whose factorisation is written out row by row (:func:`_lower_inverse`,
#: :func:`_gram`); larger blocks use LAPACK's triangular solve and a matrix product.
UNROLL_MAX_BLOCK = 3 * PAIR_MAX_PER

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
      pair_stiffness: (n_layers - 1, ne, ne) the tets' K summed onto the ne distinct edges of each layer pair
        (the energy is 1/4 s^T C s over a pair's edges, summed over pairs), N/m^3.
      pair_rest_sq: (n_layers - 1, ne) squared rest length of each layer pair's edges, m^2.
      pair_root: (n_layers - 1, ne, 2 n_per, deg) sqrt(2) R[k, f] sigma_f[b] for the deg edges f at each pair
        vertex b (zero for padding), R a square root of the pair's C (R^T R = C): the constant factor of H's
        Gauss-Newton part 2 G^T C G = Z^T Z, Z = sqrt(2) R G (:func:`hessian_blocks`).
      pair_edges: static ((a, b), ...) the ne distinct edges of a layer pair as local vertex indices, a < b
        (0..n_per-1 the lower layer, n_per..2 n_per-1 the upper one). The grid repeats the same tets between
        every two layers (checked by :func:`pair_topology`); tets are sorted by layer pair.
      tet_edges: static (tets_per_pair tuples of 6) the pair edge of each of a pattern tet's 6 edges.
      n_layers, n_per: static layer count and vertices per layer.
      pinned_ids, held_ids: static vertex indices of the clamped vertices and of those the gripper holds.
    """

    x0: jax.Array
    tets: jax.Array
    stiffness: jax.Array
    rest_sq: jax.Array
    mass: jax.Array
    gravity: jax.Array
    damping: jax.Array
    timestep: jax.Array
    pair_stiffness: jax.Array
    pair_rest_sq: jax.Array
    pair_root: jax.Array
    pair_edges: tuple = struct.field(pytree_node=False)
    tet_edges: tuple = struct.field(pytree_node=False)
    n_layers: int = struct.field(pytree_node=False)
    n_per: int = struct.field(pytree_node=False)
    pinned_ids: tuple = struct.field(pytree_node=False)
    held_ids: tuple = struct.field(pytree_node=False)

    @property
    def tetwise(self) -> bool:
        """Whether the engine works tet by tet: a mesh loaded without layer-pair edge fields (``pair_edges``
        empty; :func:`mjx_dlo.sim.scene.load` does so above :data:`PAIR_MAX_PER` vertices per layer, where the
        pair fields and their unrolled kernels would be large)."""
        return not self.pair_edges

    @property
    def masked(self) -> bool:
        """Whether the gripper holds only part of the top layer (the authors' attachment): the top layer is then
        the last block, with its held vertices' dofs fixed (:attr:`free_dofs`)."""
        top = range((self.n_layers - 1) * self.n_per, self.n_layers * self.n_per)
        return not set(top) <= set(self.held_ids)

    @property
    def n_free_layers(self) -> int:
        """Layers in the Hessian's blocks: those between the clamp and the top layer, and the top layer if
        :attr:`masked`."""
        return self.n_layers - 1 if self.masked else self.n_layers - 2

    @property
    def block(self) -> int:
        """Size of one Hessian block: 3 coordinates x vertices per layer."""
        return 3 * self.n_per

    @property
    def free(self) -> slice:
        """Slice of the blocks' vertices in the layer-major vertex order (all free unless :attr:`masked`)."""
        return slice(self.n_per, (1 + self.n_free_layers) * self.n_per)

    @property
    def held(self) -> slice | np.ndarray:
        """Index of the gripper-held vertices: a slice when they are one run of the vertex order."""
        return _index(self.held_ids)

    @property
    def pinned(self) -> slice | np.ndarray:
        """Index of the clamped vertices: a slice when they are one run of the vertex order."""
        return _index(self.pinned_ids)

    @property
    def free_dofs(self) -> np.ndarray:
        """(n_free_layers, 3 n_per) 1 at the blocks' free dofs, 0 at held vertices (only where :attr:`masked`)."""
        held = np.isin(np.arange(self.free.start, self.free.stop), self.held_ids)
        return np.repeat(~held, 3).reshape(self.n_free_layers, self.block).astype(float)

    @property
    def vertex_layer(self) -> np.ndarray:
        """(nvert,) the node layer of each vertex (:func:`vertex_layers`)."""
        return vertex_layers(self.x0.shape[0], self.n_layers, self.n_per, self.held_ids)


def vertex_layers(nvert: int, n_layers: int, n_per: int, held_ids) -> np.ndarray:
    """(nvert,) the node layer of each of ``nvert`` layer-major vertices; a vertex after the layers (an end-face
    centre node) is in the top layer if it is among ``held_ids``, else in the clamped one."""
    layer = np.arange(nvert) // n_per
    extra = np.arange(n_layers * n_per, nvert)
    layer[extra] = np.where(np.isin(extra, held_ids), n_layers - 1, 0)
    return layer


def _index(ids: tuple) -> slice | np.ndarray:
    """A static vertex index: a slice for a run of consecutive ``ids`` (a slice, not a gather, in XLA)."""
    if ids and list(ids) == list(range(ids[0], ids[0] + len(ids))):
        return slice(ids[0], ids[0] + len(ids))
    return np.asarray(ids, dtype=np.int32)


def on_free(fm: FlexModel, a: jax.Array) -> jax.Array:
    """The rows of ``a`` (nvert, 3) at the blocks' vertices (:attr:`FlexModel.free`), zero at held ones: (nfree, 3)."""
    out = a[fm.free]
    return out * fm.free_dofs.reshape(-1, 3) if fm.masked else out


def _mask_blocks(fm: FlexModel, diag: jax.Array, upper: jax.Array) -> tuple[jax.Array, jax.Array]:
    """H's blocks with the held vertices' rows and columns those of the identity (:attr:`FlexModel.masked`)."""
    if not fm.masked:
        return diag, upper
    m = fm.free_dofs
    diag = m[:, :, None] * diag * m[:, None, :] + jax.vmap(jnp.diag)(1.0 - m)
    return diag, m[:-1, :, None] * upper * m[1:, None, :]


def layer_fields(
    tets: np.ndarray, stiffness: np.ndarray, rest_sq: np.ndarray, n_layers: int, n_per: int, regular: bool = True,
    vertex_layer: np.ndarray | None = None,
) -> dict:
    """The layer-pair fields of :class:`FlexModel` (:func:`pair_topology`) for a ``regular`` grid (every vertex in
    a layer, the whole top layer held) of up to :data:`PAIR_MAX_PER` vertices per layer; empty ones (a
    :attr:`FlexModel.tetwise` mesh) otherwise, whose tets need only join adjacent layers (:func:`check_layered`,
    ``vertex_layer`` as there)."""
    if regular and n_per <= PAIR_MAX_PER:
        return pair_topology(tets, stiffness, rest_sq, n_layers, n_per)
    check_layered(tets, n_per, vertex_layer)
    empty = np.zeros((0,))
    return {"pair_stiffness": empty, "pair_rest_sq": empty, "pair_root": empty, "pair_edges": (), "tet_edges": ()}


def check_layered(tets: np.ndarray, n_per: int, vertex_layer: np.ndarray | None = None) -> np.ndarray:
    """The lower layer (ntet,) of each of ``tets`` (ntet, 4); raises ValueError unless every tet joins adjacent
    node layers only and the tets are sorted by layer pair (what makes the Hessian block-tridiagonal).
    ``vertex_layer`` (nvert,): each vertex's layer, for vertices outside the layer-major run (default
    index // n_per)."""
    layer = tets // n_per if vertex_layer is None else vertex_layer[tets]
    lo = layer.min(axis=1)
    if np.any(layer.max(axis=1) - lo > 1) or np.any(np.diff(lo) < 0):
        raise ValueError("tetrahedra must join adjacent node layers only, sorted by layer pair")
    return lo


def pair_topology(
    tets: np.ndarray, stiffness: np.ndarray, rest_sq: np.ndarray, n_layers: int, n_per: int
) -> dict:
    """The layer-pair edge fields of :class:`FlexModel` from tets (ntet, 4) sorted by layer pair, their
    stiffness (ntet, 6, 6) and squared rest lengths (ntet, 6).

    Each tet edge is one of its layer pair's distinct edges; the pair's C sums the tets' K over them, so
    that the per-tet energies 1/4 s_t^T K_t s_t add up to 1/4 s^T C s (s depends on the edge only).

    Raises ValueError if a tet spans more than two layers, the layer pairs do not all hold the same tets
    (shifted by a layer), or two tets disagree on an edge's rest length: then the Hessian is not
    block-tridiagonal with a repeating pattern.
    """
    lo = check_layered(tets, n_per)
    n_pairs = n_layers - 1
    if len(tets) % n_pairs:
        raise ValueError("every layer pair must hold the same number of tetrahedra")
    local = (tets - lo[:, None] * n_per).reshape(n_pairs, -1, 4)
    if np.any(local != local[:1]):
        raise ValueError("every layer pair must hold the same tetrahedra (a regular grid)")
    pattern = local[0]
    ends = np.sort(pattern[:, TET_EDGES], axis=-1)  # (tpp, 6, 2)
    edges, ids = np.unique(ends.reshape(-1, 2), axis=0, return_inverse=True)
    ids = ids.reshape(len(pattern), 6)
    ne = len(edges)
    c = np.zeros((n_pairs, ne, ne))
    rest = np.full((n_pairs, ne), np.nan)
    k = stiffness.reshape(n_pairs, len(pattern), 6, 6)
    r = rest_sq.reshape(n_pairs, len(pattern), 6)
    for t in range(len(pattern)):
        np.add.at(c, (slice(None), ids[t][:, None], ids[t][None, :]), k[:, t])
        seen = ~np.isnan(rest[:, ids[t]])
        if not np.allclose(rest[:, ids[t]][seen], r[:, t][seen], rtol=1e-9, atol=0):
            raise ValueError("tetrahedra disagree on the rest length of a shared edge")
        rest[:, ids[t]] = r[:, t]
    pair_edges, tet_edges = tuple(map(tuple, edges.tolist())), tuple(map(tuple, ids.tolist()))
    st = _pair_static(pair_edges, tet_edges, n_per)
    root = _square_root(c)
    root_pad = np.pad(root, ((0, 0), (0, 0), (0, 1)))  # column ne: the padding edge
    return {
        "pair_stiffness": c,
        "pair_rest_sq": rest,
        "pair_root": np.sqrt(2.0) * root_pad[:, :, st["vert_edges"]] * st["vert_sign"],
        "pair_edges": pair_edges,
        "tet_edges": tet_edges,
    }


def _square_root(c: np.ndarray) -> np.ndarray:
    """R with R^T R = C for each symmetric positive semi-definite C (..., n, n) (from its eigendecomposition).

    Raises ValueError if a C has a clearly negative eigenvalue (then the energy 1/4 s^T C s is not convex in s).
    """
    w, q = np.linalg.eigh(c)
    if np.any(w < -1e-9 * np.abs(w).max(axis=-1, keepdims=True)):
        raise ValueError("the summed edge stiffness of a layer pair is not positive semi-definite")
    return np.sqrt(np.maximum(w, 0.0))[..., :, None] * np.swapaxes(q, -1, -2)


def pair_root(fm: FlexModel, pair_stiffness: jax.Array) -> jax.Array:
    """:attr:`FlexModel.pair_root` for another ``pair_stiffness`` (n_layers - 1, ne, ne) on ``fm``'s mesh (in JAX,
    from its eigendecomposition: R^T R = C, what the Hessian needs, whatever the eigenvectors' signs)."""
    w, q = jnp.linalg.eigh(pair_stiffness)
    root = jnp.sqrt(jnp.maximum(w, 0.0))[..., :, None] * jnp.swapaxes(q, -1, -2)
    st = _static(fm)
    root_pad = jnp.pad(root, ((0, 0), (0, 0), (0, 1)))
    return np.sqrt(2.0) * root_pad[:, :, st["vert_edges"]] * st["vert_sign"]


# --------------------------------------------------------------------------- forces and energy
#
# The elastic energy is computed over the distinct edges of each layer pair (about half the tets' edges,
# each edge's strain once) with the pair's summed stiffness C; the tet-by-tet form (``_edges``,
# ``_tension``, ``_scatter_edges``) is kept where a term clips per tet (MuJoCo's H in the dynamics).


@functools.cache
def _pair_static(pair_edges: tuple, tet_edges: tuple, n_per: int) -> dict[str, np.ndarray]:
    """Constant index and sign arrays of a layer pair's edges (see :class:`FlexModel`)."""
    e = np.array(pair_edges, dtype=np.int32).reshape(-1, 2)
    ne, nv = len(e), 2 * n_per
    inc = np.zeros((ne, nv))  # sigma_e: +1 at e0, -1 at e1 (g_e = x_e0 - x_e1)
    inc[np.arange(ne), e[:, 0]] = 1.0
    inc[np.arange(ne), e[:, 1]] = -1.0
    at = [np.flatnonzero(inc[:, a]) for a in range(nv)]
    deg = max(len(a) for a in at)
    vert_edges = np.full((nv, deg), ne, np.int32)  # the edges at each vertex, padded with edge ne (zero)
    vert_sign = np.zeros((nv, deg))
    for a, ids in enumerate(at):
        vert_edges[a, : len(ids)] = ids
        vert_sign[a, : len(ids)] = inc[ids, a]
    tet = np.array(tet_edges, dtype=np.int32)
    to_edge = np.zeros((tet.size, ne))  # sums per-tet-edge values onto the pair's edges
    to_edge[np.arange(tet.size), tet.reshape(-1)] = 1.0
    return {"inc": inc, "outer": np.einsum("ea,eb->eab", inc, inc),
            "vert_edges": vert_edges, "vert_sign": vert_sign, "tet": tet, "to_edge": to_edge}


def _static(fm: FlexModel) -> dict[str, np.ndarray]:
    return _pair_static(fm.pair_edges, fm.tet_edges, fm.n_per)


def _pair_edge_vectors(fm: FlexModel, x: jax.Array) -> jax.Array:
    """g_e = x_e0 - x_e1 of every layer pair's edges, coordinate-major: (3, n_layers - 1, ne), m.

    Coordinate-major (x (nvert, 3) -> (3, ...)) so that the dot products over the 3 coordinates are sums of
    three arrays, not reductions over a minor axis of length 3, which XLA's CPU backend compiles into slow
    library reductions (``benchmarks/RESULTS.md``, "Elastic force and Hessian kernels")."""
    xl = x.T.reshape(3, fm.n_layers, fm.n_per)
    xp = jnp.concatenate([xl[:, :-1], xl[:, 1:]], axis=2)  # (3, pairs, 2 n_per)
    # Static slices, not an index gather: XLA's CPU fusion emitters compile the gather into a separate
    # transposed copy, which makes the elastic force 2x slower (benchmarks/RESULTS.md, "Elastic force and
    # Hessian kernels").
    return jnp.stack([xp[:, :, a] - xp[:, :, b] for a, b in fm.pair_edges], axis=2)


def _dot3(a: jax.Array, b: jax.Array) -> jax.Array:
    """Dot products over the leading (coordinate) axis of length 3: (3, ...) x (3, ...) -> (...)."""
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _pair_forces(fm: FlexModel, w: jax.Array, g: jax.Array) -> jax.Array:
    """Vertex forces (nvert, 3) of edge forces -w_e g_e on e0 and +w_e g_e on e1; w (pairs, ne), g as
    :func:`_pair_edge_vectors`."""
    fp = -jnp.einsum("pe,ea,jpe->jpa", w, _static(fm)["inc"], g)  # (3, pairs, 2 n_per)
    n = fm.n_per
    f = jnp.pad(fp[:, :, :n], ((0, 0), (0, 1), (0, 0))) + jnp.pad(fp[:, :, n:], ((0, 0), (1, 0), (0, 0)))
    return f.reshape(3, -1).T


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


def _vectors(fm: FlexModel, x: jax.Array) -> jax.Array:
    """Edge vectors of ``x`` (nvert, 3): the layer pairs' distinct edges (3, pairs, ne) (:func:`_pair_edge_vectors`)
    or, on a :attr:`FlexModel.tetwise` mesh, every tet's (ntet, 6, 3) (:func:`_edges`), m."""
    return _edges(fm, x) if fm.tetwise else _pair_edge_vectors(fm, x)


def _dot(fm: FlexModel, a: jax.Array, b: jax.Array) -> jax.Array:
    """Per-edge dot products of two :func:`_vectors` arrays."""
    return jnp.sum(a * b, axis=-1) if fm.tetwise else _dot3(a, b)


def _strain(fm: FlexModel, g: jax.Array) -> jax.Array:
    """s_e = |g_e|^2 - L0_e^2 of :func:`_vectors`' edges, m^2."""
    return _dot(fm, g, g) - (fm.rest_sq if fm.tetwise else fm.pair_rest_sq)


def _times_stiffness(fm: FlexModel, s: jax.Array) -> jax.Array:
    """K s per tet, or C s per layer pair (the tets' t = K s summed over the tets sharing each edge), of per-edge
    values ``s``: tensions (N/m) for strains."""
    return jnp.einsum("pef,pf->pe", fm.stiffness if fm.tetwise else fm.pair_stiffness, s)


def _edge_forces(fm: FlexModel, w: jax.Array, g: jax.Array) -> jax.Array:
    """Vertex forces (nvert, 3) of edge forces -w_e g_e on e0 and +w_e g_e on e1 (``w`` per edge of ``g``)."""
    return _scatter_edges(fm, w[..., None] * g, fm.x0.shape[0]) if fm.tetwise else _pair_forces(fm, w, g)


def elastic_force(fm: FlexModel, x: jax.Array) -> jax.Array:
    """Elastic force on every vertex, (nvert, 3) N; equals MuJoCo's ``d.qfrc_spring``."""
    g = _vectors(fm, x)
    return _edge_forces(fm, _times_stiffness(fm, _strain(fm, g)), g)


def damping_force(fm: FlexModel, x: jax.Array, v: jax.Array) -> jax.Array:
    """Rayleigh damping force (nvert, 3) N at positions x (m), velocities v (m/s); equals ``d.qfrc_damper``."""
    g = _vectors(fm, x)
    dv = _vectors(fm, v)
    length = jnp.sqrt(_dot(fm, g, g))
    ldot = _dot(fm, g, dv) / length
    sd = fm.damping * (2.0 * length * ldot - fm.timestep * ldot**2)
    return _edge_forces(fm, _times_stiffness(fm, sd), g)


def edge_tensions(fm: FlexModel, x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The edges' vectors ``g`` and tensions ``t`` at ``x`` (nvert, 3) m: what :func:`net_force` and
    :func:`line_energy` take, computed once for both."""
    g = _vectors(fm, x)
    return g, _times_stiffness(fm, _strain(fm, g))


def net_force(fm: FlexModel, g: jax.Array, t: jax.Array) -> jax.Array:
    """Elastic plus gravity force on every vertex (nvert, 3) N from :func:`edge_tensions`' ``g`` and ``t``."""
    return _edge_forces(fm, t, g) + gravity_force(fm)


def gravity_force(fm: FlexModel) -> jax.Array:
    """Weight of every vertex, (nvert, 3) N."""
    return fm.mass[:, None] * fm.gravity[None, :]


def energy(fm: FlexModel, x: jax.Array) -> jax.Array:
    """Potential energy (elastic 1/4 s^T C s plus gravity), J. Its negative gradient is the total force."""
    s = _strain(fm, _vectors(fm, x))
    elastic = 0.25 * jnp.sum(s * _times_stiffness(fm, s))
    return elastic - jnp.sum(fm.mass[:, None] * fm.gravity[None, :] * x)


def line_energy(fm: FlexModel, x: jax.Array, g: jax.Array, t: jax.Array, dx: jax.Array):
    """The energy along a line, E(x + a dx) - E(x) = a (c1 + a (c2 + a (c3 + a c4))), exactly.

    The strains are quadratic in a, so the elastic energy is a quartic (gravity adds to c1). The
    differences come without the cancellation of subtracting two energies, and one evaluation serves every
    trial step length. ``g``, ``t``: edges and tensions at x (:func:`edge_tensions`); dx (nvert, 3).
    Returns: (E(x), (4,) coefficients c1..c4), J and J/m^k.
    """
    dg = _vectors(fm, dx)
    s0 = _strain(fm, g)
    s1 = 2.0 * _dot(fm, g, dg)
    s2 = _dot(fm, dg, dg)
    k1 = _times_stiffness(fm, s1)
    k2 = _times_stiffness(fm, s2)
    weight = fm.mass[:, None] * fm.gravity[None, :]
    e0 = 0.25 * jnp.sum(s0 * t) - jnp.sum(weight * x)
    c1 = 0.5 * jnp.sum(s1 * t) - jnp.sum(weight * dx)
    c2 = 0.25 * jnp.sum(s1 * k1) + 0.5 * jnp.sum(s2 * t)
    c3 = 0.5 * jnp.sum(s1 * k2)
    c4 = 0.25 * jnp.sum(s2 * k2)
    return e0, jnp.stack([c1, c2, c3, c4])


# --------------------------------------------------------------------------- the matrix H


def hessian_blocks(
    fm: FlexModel, x: jax.Array, compressive: jax.Array | float = 0.0
) -> tuple[jax.Array, jax.Array]:
    """H restricted to the free vertices, as block-tridiagonal blocks.

    ``compressive=0`` gives MuJoCo's H (Gauss-Newton plus the tensile part of the geometric term, clipped
    tet by tet; positive semi-definite); ``compressive=1`` the exact Hessian of :func:`energy` (may be
    indefinite). Per layer pair, with edges e, f and their incidence sigma:

      H = sum_ef 2 C_ef (sigma_e sigma_f^T) (x) (g_e g_f^T) + sum_e tau_e (sigma_e sigma_e^T) (x) I3,

    tau_e the geometric coefficient (T_e = (C s)_e for the exact Hessian). The Gauss-Newton part is
    2 G^T C G = Z^T Z with G_e = sigma_e^T (x) g_e^T and Z = sqrt(2) R G (R^T R = C, constant, from load:
    ``FlexModel.pair_root``). Z is one sparse contraction over the edges at each vertex (Z_k,b = sum_{f at b}
    sqrt(2) R_kf sigma_f g_f), split into the columns of the pair's lower and upper layer, Z = [Z_lo Z_up].
    A free layer's diagonal block is then Z_up^T Z_up of the pair below plus Z_lo^T Z_lo of the pair above,
    and an off-diagonal block Z_lo^T Z_up of one pair (:func:`_gram`; two sums, not one over the stacked Z,
    whose concatenation XLA fused badly): no per-tet 12 x 12 blocks, no assembly, and no pair block that is
    not needed.

    Returns:
      diag: (n_free_layers, 3 n_per, 3 n_per) diagonal blocks, N/m.
      upper: (n_free_layers - 1, 3 n_per, 3 n_per) blocks H[k, k+1] (H[k+1, k] is their transpose).
      Where :attr:`FlexModel.masked`, the held vertices' rows and columns are the identity's.
    """
    if fm.tetwise:
        return _mask_blocks(fm, *_tet_hessian_blocks(fm, x, compressive))
    st = _static(fm)
    n, nb, n_pairs = fm.n_per, fm.block, fm.n_layers - 1
    g = _pair_edge_vectors(fm, x)
    s = _strain(fm, g)
    if isinstance(compressive, (int, float)) and compressive == 1.0:
        tau = _times_stiffness(fm, s)
    else:
        kt = fm.stiffness.reshape(n_pairs, *st["tet"].shape, 6)
        t = jnp.einsum("ptef,ptf->pte", kt, s[:, st["tet"]])  # the tets' own tensions
        tg = jnp.maximum(t, 0.0) + compressive * jnp.minimum(t, 0.0)
        tau = tg.reshape(n_pairs, -1) @ st["to_edge"]
    gpad = jnp.pad(g, ((0, 0), (0, 0), (0, 1)))
    z = jnp.einsum("pkbm,jpbm->pkbj", fm.pair_root, gpad[:, :, st["vert_edges"]])  # (pairs, ne, 2 n_per, 3)
    z_lo = z[:, :, :n].reshape(n_pairs, -1, nb)
    z_up = z[:, :, n:].reshape(n_pairs, -1, nb)
    geo = jnp.einsum("pe,eab->pab", tau, st["outer"])  # (pairs, 2 n_per, 2 n_per)
    eye = jnp.eye(3)

    def kron_eye(a):  # (m, n_per, n_per) -> (m, nb, nb): a (x) I3
        return (a[:, :, None, :, None] * eye[None, None, :, None, :]).reshape(a.shape[0], nb, nb)

    diag = _gram(z_up[:-1], z_up[:-1]) + _gram(z_lo[1:], z_lo[1:]) + kron_eye(geo[:-1, n:, n:] + geo[1:, :n, :n])
    upper = _gram(z_lo[1:-1], z_up[1:-1]) + kron_eye(geo[1:-1, :n, n:])
    return diag, upper


def _tet_hessian_blocks(fm: FlexModel, x: jax.Array, compressive: jax.Array | float) -> tuple[jax.Array, jax.Array]:
    """:func:`hessian_blocks` tet by tet (:attr:`FlexModel.tetwise` meshes): each tet's 12 x 12 H,

      H_t[(a, i), (b, j)] = 2 sum_ef sigma_ea g_ei K_ef sigma_fb g_fj + sum_e tau_e sigma_ea sigma_eb delta_ij,

    added into the diagonal and upper blocks at its vertices' layers and slots (terms at the pinned or held
    layers dropped; a term whose first vertex lies a layer above its second is the transpose of one kept)."""
    g = _edges(fm, x)
    t = _tension(fm, g)
    exact = isinstance(compressive, (int, float)) and compressive == 1.0
    tau = t if exact else jnp.maximum(t, 0.0) + compressive * jnp.minimum(t, 0.0)
    gv = jnp.einsum("tei,ea->teai", g, TET_INCIDENCE)  # (ntet, 6, 4, 3): sigma_ea g_e
    h = 2.0 * jnp.einsum("teai,tef,tfbj->tabij", gv, fm.stiffness, gv)
    geo = jnp.einsum("te,ea,eb->tab", tau, TET_INCIDENCE, TET_INCIDENCE)
    h = h + geo[..., None, None] * jnp.eye(3)  # (ntet, 4, 4, 3, 3)
    n, nf = fm.n_per, fm.n_free_layers
    layer, slot = fm.tets // n, fm.tets % n
    la, lb = layer[:, :, None], layer[:, None, :]
    keep = (la >= 1) & (la <= nf) & (lb <= nf) & ((lb == la) | (lb == la + 1))
    blocks = 2 * nf - 1  # the diagonal blocks, then the upper ones
    block = jnp.where(lb == la, la - 1, nf + la - 1)
    dest = jnp.where(keep, (block * n + slot[:, :, None]) * n + slot[:, None, :], blocks * n * n)
    out = jnp.zeros((blocks * n * n + 1, 3, 3), h.dtype).at[dest.reshape(-1)].add(h.reshape(-1, 3, 3))
    out = out[:-1].reshape(blocks, n, n, 3, 3).transpose(0, 1, 3, 2, 4).reshape(blocks, 3 * n, 3 * n)
    return out[:nf], out[nf:]


def _gram(a: jax.Array, b: jax.Array) -> jax.Array:
    """sum_k a[..., k, :, None] b[..., k, None, :]: (..., k, m), (..., k, n) -> (..., m, n).

    Written as a sum of outer products over k, which XLA's CPU backend fuses into one loop; for these small
    matrices (k = 19 edges, m = n = 12) that is about 25% faster than its batched matrix product
    (``benchmarks/RESULTS.md``, "Elastic force and Hessian kernels")."""
    out = jnp.zeros(a.shape[:-2] + (a.shape[-1], b.shape[-1]), jnp.result_type(a, b))
    for k in range(a.shape[-2]):
        out = out + a[..., k, :, None] * b[..., k, None, :]
    return out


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
    """Factor of a symmetric positive-definite block-tridiagonal matrix A = L L^T, for :func:`block_solve`.

    L is block-bidiagonal: lower-triangular L_k on its diagonal, B_k = M_k^T at (k+1, k). The recursion keeps
    the inverses of the L_k (written-out substitution) rather than the L_k: then each step is one Cholesky of
    a b x b block and two matrix products, M_k = L_k^-1 A[k, k+1] and S = A[k+1, k+1] - M_k^T M_k (a Gram
    sum, :func:`_gram`), with no triangular solve, and each step of :func:`block_solve` is a matrix-vector
    product.

    Args:
      diag: (n, b, b) diagonal blocks; upper: (n-1, b, b) blocks A[k, k+1].
    Returns:
      (L^-1, M): the inverses (n, b, b) of the L_k, and M (n-1, b, b), the transposed sub-diagonal blocks of L.
      Not positive definite: NaN entries (as ``jnp.linalg.cholesky``).
    """
    inv0 = _inverse_factor(diag[0])

    # A fori_loop indexing the blocks, not a lax.scan over them: under vmap a scan's inputs and outputs are
    # transposed to put the block axis first, and XLA fuses the Hessian's assembly into those transposes
    # (measured: Hessian + factor 1.04-1.15x slower). Not unrolled either: XLA then fuses the assembly of all
    # blocks into each step (1.5x slower). Both: benchmarks/RESULTS.md, "Block Cholesky and block solve".
    at = functools.partial(jax.lax.dynamic_index_in_dim, keepdims=False)
    put = functools.partial(jax.lax.dynamic_update_index_in_dim, axis=0)

    def body(k, carry):
        invs, ms = carry
        m = at(invs, k) @ at(upper, k)
        gram = _gram(m, m) if m.shape[-1] <= UNROLL_MAX_BLOCK else jnp.swapaxes(m, -1, -2) @ m
        return put(invs, _inverse_factor(at(diag, k + 1) - gram), k + 1), put(ms, m, k)

    init = (jnp.zeros_like(diag).at[0].set(inv0), jnp.zeros_like(upper))
    return jax.lax.fori_loop(0, diag.shape[0] - 1, body, init)


def _inverse_factor(a: jax.Array) -> jax.Array:
    """L^-1 of the Cholesky factor L of the symmetric ``a`` (..., b, b), NaN where it is not positive definite:
    written out (:func:`_lower_inverse`) up to :data:`UNROLL_MAX_BLOCK`, by LAPACK's triangular solve beyond."""
    lower = _cholesky(a)
    b = a.shape[-1]
    if b <= UNROLL_MAX_BLOCK:
        return _lower_inverse(lower)
    eye = jnp.broadcast_to(jnp.eye(b, dtype=a.dtype), a.shape)
    return jax.lax.linalg.triangular_solve(lower, eye, left_side=True, lower=True)


def _cholesky(a: jax.Array) -> jax.Array:
    """Lower Cholesky factor of the symmetric ``a`` (..., b, b), NaN where it is not positive definite.

    ``jnp.linalg.cholesky`` first symmetrises its input, (a + a^T) / 2, which takes about half as long as
    LAPACK's factorisation of a 12 x 12 block itself (profile, ``benchmarks/RESULTS.md``, "Block Cholesky and
    block solve"); the blocks here are symmetric as built."""
    return jax.lax.linalg.cholesky(a, symmetrize_input=False)


def _lower_inverse(lower: jax.Array) -> jax.Array:
    """L^-1 of lower-triangular L (..., b, b), by forward substitution written out row by row.

    For 12 x 12 blocks under ``vmap`` this is about 1.7x as fast as a batched triangular solve against the
    identity (``benchmarks/RESULTS.md``, "Block Cholesky and block solve")."""
    b = lower.shape[-1]
    eye = jnp.eye(b, dtype=lower.dtype)
    rows = []
    for i in range(b):
        acc = jnp.broadcast_to(eye[i], lower.shape[:-2] + (b,))
        for k in range(i):
            acc = acc - lower[..., i, k, None] * rows[k]
        rows.append(acc / lower[..., i, i, None])
    return jnp.stack(rows, axis=-2)


def block_solve(factor: tuple[jax.Array, jax.Array], rhs: jax.Array) -> jax.Array:
    """Solve A z = rhs with A's factor from :func:`block_cholesky`; rhs (n, b) -> z (n, b).

    Block forward substitution (y_k = L_k^-1 (rhs_k - M_{k-1}^T y_{k-1})) and back substitution
    (z_k = L_k^-T (y_k - M_k z_{k+1})), unrolled at trace time, each step a matrix-vector product: twice as
    fast under ``vmap`` as triangular solves in a ``lax.scan`` (``benchmarks/RESULTS.md``, "Block Cholesky and
    block solve"); ``tests/test_flex.py`` checks it against dense solves."""
    inv, ms = factor
    n = rhs.shape[0]
    ys = [inv[0] @ rhs[0]]
    for k in range(1, n):
        ys.append(inv[k] @ (rhs[k] - ms[k - 1].T @ ys[-1]))
    zs = [inv[-1].T @ ys[-1]]
    for k in range(n - 2, -1, -1):
        zs.append(inv[k].T @ (ys[k] - ms[k] @ zs[-1]))
    return jnp.stack(zs[::-1])


# --------------------------------------------------------------------------- dynamics


def step(fm: FlexModel, x: jax.Array, v: jax.Array, held_next: jax.Array) -> tuple[jax.Array, jax.Array]:
    """One step of MuJoCo's ``discrete`` integrator.

    The pinned vertices stay put; the held ones move to ``held_next`` during the step (their velocity for
    the step is (held_next - x_held) / h, as a gripper commanded to arrive there would have).

    Args:
      x, v: (nvert, 3) positions (m) and velocities (m/s).
      held_next: (n_held, 3) positions of the gripper-held vertices at the end of the step, m.
    Returns:
      (x, v) after one step of ``fm.timestep`` seconds.
    """
    h, beta = fm.timestep, fm.damping
    free, held = fm.free, fm.held
    v = v.at[held].set((held_next - x[held]) / h)
    v = v.at[fm.pinned].set(0.0)
    force = elastic_force(fm, x) + damping_force(fm, x, v) + gravity_force(fm)
    rhs = on_free(fm, force - h * hessian_matvec(fm, x, v))
    diag, upper = hessian_blocks(fm, x)
    c = h * h + h * beta
    m_free = jnp.repeat(fm.mass[free], 3).reshape(fm.n_free_layers, fm.block)
    diag = c * diag + jax.vmap(jnp.diag)(m_free)
    acc = block_solve(block_cholesky(diag, c * upper), rhs.reshape(fm.n_free_layers, fm.block))
    v_free = v[free] + h * acc.reshape(-1, 3)
    x = x.at[free].add(h * v_free).at[held].set(held_next)
    return x, v.at[free].set(v_free)
