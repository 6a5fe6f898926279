"""Load and compile the MultiAC6 scene with MuJoCo (through ``MjSpec``), and extract what JAX needs.

``assets/scene.xml`` (Panda + flex bar + floor, lights, cameras) is the single source of truth. Variants of
the bar (length, material, damping, mass, mesh, attachment) rewrite the ``<flexcomp>`` of ``assets/dlo.xml``
before compiling; nothing about the material is recomputed in Python: the stiffness, rest geometry and
masses are read back from the compiled ``MjModel``.

Two models are compiled: the scene as written (every free bar vertex a body of its own), from which the
JAX arrays are extracted, and the scene with the bar's held vertices (its top layer, or the authors' three top
nodes) re-assigned to the ``hand`` body (the gripper holds them rigidly), which is ``SceneModel.mj_model`` and
what MuJoCo's C engine steps.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import xml.etree.ElementTree as ET
from collections.abc import Callable
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct

from mjx_dlo.sim import flex, robot
from mjx_dlo.sim.options import Options

ASSETS = Path(__file__).resolve().parents[1] / "assets"

#: Bar geometry of the paper (REFERENCE.md): top 2.4 cm above the home TCP, axis at x = 0.554, y = 0.
BAR_TOP_Z = 0.545
BAR_AXIS_XY = (0.554, 0.0)
#: Feature points: fractions of the bar length (0.2575, 0.515, 0.7725, 0.9656 m of 1.03 m), from the clamp.
FEATURE_FRACTIONS = (0.25, 0.5, 0.75, 0.9656 / 1.03)
#: Marker thickness: feature points sit this far outside the +x face, m.
MARKER_OFFSET = 0.007


#: The paper's spacing of the bar's node layers along its axis, m (17 layers over 1.03 m).
PAPER_SPACING = 0.064375

#: The named meshes of ``load(mesh=...)``: (nodes along each side of the section, layers per paper layer gap).
#: ``paper``: one linear tetrahedron across, 6.4 cm layers (the paper's resolution, the default); ``fine``: three
#: tetrahedra across and 1.6 cm layers, elements near cubes; ``converged``: twelve across and 5.4 mm layers, the
#: bar that bends and buckles as beam theory says (``python -m mjx_dlo.sim.beam`` measures each against beam
#: theory), worked tet by tet (:attr:`mjx_dlo.sim.flex.FlexModel.tetwise`), an odd number of nodes across so that
#: it has a top centre node and takes either grasp (:data:`ATTACHMENTS`); ``authors``: the
#: paper's grid with a centre node on each end face, as the authors' ``frite.vtk`` (:func:`authors_mesh`).
MESHES = {"paper": (2, 1), "fine": (4, 4), "converged": (13, 12), "authors": (2, 1)}

#: How the gripper holds the bar (``load(attachment=...)``): ``top``: its whole top layer (and the top centre
#: node of the authors' mesh); ``authors``: as the authors' PyBullet scene, the top centre node and the two top
#: corners nearest the finger anchors (:data:`FINGER_ANCHORS`), the other two corners free.
ATTACHMENTS = ("top", "authors")

#: The authors' finger anchors (REFERENCE.md: [0.025, -/+0.01, -0.02] in the finger links' frames, whose axes
#: are the hand's), x and y in the TCP frame, m: the two top corners nearest them are held; they are the +x
#: ones of the bar at home. The anchor offsets only choose the nodes: PyBullet attaches a node where it stands.
FINGER_ANCHORS = ((0.025, -0.01), (0.025, 0.01))


def variant_args(mesh: str = "paper", attachment: str = "top") -> list[str]:
    """The ``train.py`` overrides that select a scene: those of ``mesh`` and ``attachment`` that are not the
    default scene's (``["mesh=authors", "attachment=authors"]``; empty on the default scene)."""
    return [f"{k}={v}" for k, v, default in (("mesh", mesh, "paper"), ("attachment", attachment, "top"))
            if v != default]


def mesh_overrides(mesh: str, length: float = 1.03) -> dict[str, int]:
    """The scene overrides (``section_nodes``, ``layers``) of ``mesh``: a name of :data:`MESHES` (its layers set
    by the bar's ``length``, m) or ``NxL`` (N nodes along each side of the section, L layers).

    Raises ValueError for anything else."""
    key = str(mesh).strip().lower()
    if key in MESHES:
        n, refine = MESHES[key]
        return {"section_nodes": n, "layers": max(3, round(length * refine / PAPER_SPACING) + 1),
                "end_centres": key == "authors"}
    try:
        n, layers = (int(v) for v in key.split("x"))
    except ValueError:
        raise ValueError(f"unknown mesh {mesh!r}: a name of {tuple(MESHES)} or NxL (e.g. 3x33: 3 nodes along each "
                         "side of the section, 33 layers)") from None
    return {"section_nodes": n, "layers": layers, "end_centres": False}


@dataclasses.dataclass(frozen=True)
class SceneParams:
    """A variant of the bar. Defaults are the paper's bar.

    Attributes:
      length: bar length, m (the top stays 2.4 cm above the home TCP; the clamp moves).
      young: Young's modulus, Pa.  poisson: Poisson's ratio.  damping: Rayleigh damping beta, s.
      mass: total mass, kg; None keeps the paper's density (0.2 kg per 1.03 m).
      width: side of the square section, m.
      layers: node layers along the axis; None keeps the paper's spacing (17 layers for 1.03 m).
      section_nodes: nodes along each side of the section (2: one element across, the paper's mesh).
      timestep: MuJoCo timestep for the ``discrete`` integrator, s.
      end_centres: the authors' mesh (:func:`authors_mesh`): a centre node on each end face (section_nodes 2).
      attachment: how the gripper holds the bar, one of :data:`ATTACHMENTS`.
    """

    length: float = 1.03
    young: float = 2.5e6
    poisson: float = 0.3
    damping: float = 0.01
    mass: float | None = None
    width: float = 0.05
    layers: int | None = None
    section_nodes: int = 2
    timestep: float = 0.005
    end_centres: bool = False
    attachment: str = "top"

    def resolved(self) -> SceneParams:
        """Fill in the derived defaults (mass, layers) and validate."""
        layers = self.layers if self.layers is not None else max(3, round(self.length / PAPER_SPACING) + 1)
        mass = self.mass if self.mass is not None else 0.2 * self.length / 1.03
        p = dataclasses.replace(self, layers=int(layers), mass=float(mass))
        checks = {
            "length": 0.2 <= p.length <= 2.0,
            "young": p.young > 0,
            "poisson": 0.0 <= p.poisson < 0.5,
            "damping": p.damping >= 0,
            "mass": p.mass > 0,
            "width": 0.0 < p.width < 0.5,
            "layers": 3 <= p.layers <= 400,
            "section_nodes": 2 <= p.section_nodes <= 16,
            "timestep": 0.0 < p.timestep <= 0.1,
            "attachment": p.attachment in ATTACHMENTS,
        }
        bad = [f"{k}={getattr(p, k)!r}" for k, ok in checks.items() if not ok]
        if bad:
            raise ValueError(f"invalid scene parameters: {', '.join(bad)} (attachment: one of {ATTACHMENTS})")
        if p.end_centres and p.section_nodes != 2:
            raise ValueError("the authors' mesh (end_centres) has one element across: section_nodes must be 2")
        if p.attachment == "authors" and not (p.end_centres or p.section_nodes % 2):
            raise ValueError("attachment='authors' holds the top centre node: use mesh='authors', mesh='converged' "
                             f"or an odd section_nodes (got {p.section_nodes})")
        return p


# --------------------------------------------------------------------------- MJCF


def _read_xml(path: Path) -> ET.Element:
    if not path.is_file():
        raise FileNotFoundError(f"MJCF file not found: {path}")
    try:
        return ET.parse(path).getroot()
    except ET.ParseError as err:
        raise ValueError(f"cannot parse MJCF {path}: {err}") from err


def _dlo_root(p: SceneParams, path: Path) -> ET.Element:
    """assets/dlo.xml with its <flexcomp> rewritten for the variant ``p``."""
    root = _read_xml(path)
    fc = root.find(".//flexcomp")
    if fc is None:
        raise ValueError(f"{path} has no <flexcomp>")
    n, nl = p.section_nodes, p.layers
    if p.end_centres:
        points, tets = authors_mesh(p)
        for key in ("count", "spacing", "pos"):
            fc.attrib.pop(key, None)
        fc.set("type", "direct")
        fc.set("point", " ".join(f"{v:.10g}" for v in points.reshape(-1)))
        fc.set("element", " ".join(str(int(i)) for i in tets.reshape(-1)))
    else:
        fc.set("count", f"{n} {n} {nl}")
        fc.set("spacing", f"{p.width / (n - 1):.10g} {p.width / (n - 1):.10g} {p.length / (nl - 1):.10g}")
        fc.set("pos", f"{BAR_AXIS_XY[0]} {BAR_AXIS_XY[1]} {BAR_TOP_Z - p.length / 2:.10g}")
    fc.set("mass", f"{p.mass:.10g}")
    el = fc.find("elasticity")
    el.set("young", f"{p.young:.10g}")
    el.set("poisson", f"{p.poisson:.10g}")
    el.set("damping", f"{p.damping:.10g}")
    pin = fc.find("pin")
    if p.end_centres:
        pin.attrib.pop("gridrange", None)
        pin.set("id", " ".join(map(str, pinned_ids(p))))
    else:
        pin.set("gridrange", f"0 0 0 {n - 1} {n - 1} 0")
    return root


def rest_positions(p: SceneParams) -> np.ndarray:
    """(nvert, 3) the bar's vertices at rest in the world, m, in the JAX vertex order: layer by layer from the
    clamp, within a layer by x then y, then the authors' end-face centre nodes (bottom, top)."""
    n, nl = p.section_nodes, p.layers
    side = np.linspace(-p.width / 2, p.width / 2, n)
    z = BAR_TOP_Z - p.length + p.length * np.arange(nl) / (nl - 1)
    ix, iy = np.meshgrid(side, side, indexing="ij")
    xy = np.stack([ix.reshape(-1), iy.reshape(-1)], axis=-1) + np.asarray(BAR_AXIS_XY)
    grid = np.concatenate([np.column_stack([xy, np.full(n * n, zk)]) for zk in z])
    if not p.end_centres:
        return grid
    return np.concatenate([grid, [[*BAR_AXIS_XY, z[0]], [*BAR_AXIS_XY, z[-1]]]])


#: The tets between two node layers of the paper's grid (local indices: 0-3 the lower layer's 4 nodes by x then
#: y, 4-7 the upper layer's), as MuJoCo's flexcomp grid makes them: every face diagonal joins (x-, y+) to (x+, y-)
#: on the end faces, so consecutive cells conform.
_CELL_TETS = np.array([[0, 1, 2, 5], [0, 2, 4, 5], [2, 1, 3, 5], [2, 3, 7, 5], [2, 6, 4, 5], [2, 7, 6, 5]])
#: The triangles of a cell's four side faces, with the grid's diagonals.
_SIDE_TRIANGLES = np.array([[0, 1, 5], [0, 5, 4], [2, 3, 7], [2, 7, 6], [0, 2, 4], [2, 6, 4], [1, 3, 5], [3, 7, 5]])


def authors_mesh(p: SceneParams) -> tuple[np.ndarray, np.ndarray]:
    """The authors' mesh (REFERENCE.md, ``frite.vtk``): ``p.layers`` levels of the section's 4 corners and a
    centre node on each end face (70 nodes, 104 tetrahedra for 17 levels). Their file is not shipped; this is
    built from its description: the inner cells are split as MuJoCo's grid splits them (6 tets), and each end
    cell is the star of its face centre over the cell's other 5 faces (10 tets), which conforms with its
    neighbour. Their file's section is turned 45 degrees, which their scene turns back: the section is
    axis-aligned, as here.

    Returns: points (nvert, 3) world m in the JAX vertex order (:func:`rest_positions`), and tets (ntet, 4) int,
    oriented as MuJoCo's grid orients its tets, sorted by layer pair.
    """
    points = rest_positions(p)
    nl, centre = p.layers, (p.layers * 4, p.layers * 4 + 1)
    cells = []
    for k in range(nl - 1):
        local = np.arange(4 * k, 4 * k + 8)
        if k in (0, nl - 2):
            face = np.array([[4, 5, 6], [5, 7, 6]]) if k == 0 else np.array([[0, 1, 2], [2, 1, 3]])
            tris = local[np.concatenate([face, _SIDE_TRIANGLES])]
            cells.append(np.column_stack([np.full(len(tris), centre[0] if k == 0 else centre[1]), tris]))
        else:
            cells.append(local[_CELL_TETS])
    tets = np.concatenate(cells)
    edges = points[tets[:, 1:]] - points[tets[:, :1]]
    flip = np.linalg.det(edges) > 0  # MuJoCo's grid tets have a negative triple product (x1-x0, x2-x0, x3-x0)
    tets[flip] = tets[flip][:, [0, 2, 1, 3]]
    return points, tets


def pinned_ids(p: SceneParams) -> tuple[int, ...]:
    """JAX indices of the clamped vertices: the bottom layer (and the authors' bottom centre node)."""
    n_per = p.section_nodes**2
    return tuple(range(n_per)) + ((p.layers * n_per,) if p.end_centres else ())


def held_ids(p: SceneParams, tcp_rot: np.ndarray | None = None) -> tuple[int, ...]:
    """JAX indices of the gripper-held vertices for ``p.attachment`` (:data:`ATTACHMENTS`), sorted; ``tcp_rot``
    (3, 3): the TCP's orientation at home (default pointing down, its x axis along the world's)."""
    n_per = p.section_nodes**2
    top = list(range((p.layers - 1) * n_per, p.layers * n_per))
    if p.end_centres:
        top.append(p.layers * n_per + 1)
    if p.attachment == "top":
        return tuple(top)
    rot = np.diag([1.0, -1.0, -1.0]) if tcp_rot is None else np.asarray(tcp_rot)
    x = rest_positions(p)
    local = (x[top, :2] - np.asarray(BAR_AXIS_XY)) @ rot[:2, :2]  # top nodes in the TCP frame's x, y
    corner = np.all(np.isclose(np.abs(local), p.width / 2), axis=1)
    centre = np.all(np.isclose(local, 0.0, atol=1e-9), axis=1)
    chosen = {top[int(np.flatnonzero(centre)[0])]}
    for anchor in FINGER_ANCHORS:
        d = np.where(corner, np.linalg.norm(local - np.asarray(anchor), axis=1), np.inf)
        chosen.add(top[int(np.argmin(d))])
    return tuple(sorted(chosen))


def _add_pins(fc: ET.Element, p: SceneParams, ids) -> None:
    """``<pin>`` children of the ``<flexcomp>`` ``fc`` for the JAX vertices ``ids``: whole node layers as one grid
    range each, single grid nodes as their own, the authors' mesh (its points in the JAX order) by id."""
    ids = sorted(int(i) for i in ids)
    if p.end_centres:
        ET.SubElement(fc, "pin").set("id", " ".join(map(str, ids)))
        return
    n, n_per = p.section_nodes, p.section_nodes**2
    layers = [k for k in range(p.layers) if set(range(k * n_per, (k + 1) * n_per)) <= set(ids)]
    for first, last in _runs(layers):
        ET.SubElement(fc, "pin").set("gridrange", f"0 0 {first} {n - 1} {n - 1} {last}")
    for v in ids:
        k, slot = divmod(v, n_per)
        if k not in layers:
            i, j = divmod(slot, n)
            ET.SubElement(fc, "pin").set("gridrange", f"{i} {j} {k} {i} {j} {k}")


def _runs(values: list[int]) -> list[tuple[int, int]]:
    """The runs of consecutive integers in the sorted ``values``: [(first, last), ...]."""
    out: list[tuple[int, int]] = []
    for v in values:
        if out and v == out[-1][1] + 1:
            out[-1] = (out[-1][0], v)
        else:
            out.append((v, v))
    return out


def scene_xml(p: SceneParams, scene_path: Path | None = None) -> str:
    """The scene's MJCF as one string, includes inlined, the bar rewritten for ``p``."""
    scene_path = Path(scene_path) if scene_path is not None else ASSETS / "scene.xml"
    root = _read_xml(scene_path)
    for parent in list(root.iter()):
        for i, child in enumerate(list(parent)):
            if child.tag != "include":
                continue
            inc = scene_path.parent / child.get("file", "")
            sub = _dlo_root(p, inc) if inc.name == "dlo.xml" else _read_xml(inc)
            parent.remove(child)
            for j, grand in enumerate(list(sub)):
                parent.insert(i + j, grand)
    root.find("option").set("timestep", f"{p.timestep:.10g}")
    clamp = root.find(".//geom[@name='clamp']")
    if clamp is not None:
        clamp.set("pos", f"{BAR_AXIS_XY[0]} {BAR_AXIS_XY[1]} {BAR_TOP_Z - p.length - 0.02:.10g}")
    _merge_sections(root)
    return ET.tostring(root, encoding="unicode")


#: MJCF elements that only change how the scene looks: left out of the scene hash.
VISUAL_ONLY = ("camera", "light", "visual")


def physics_hash(xml: str) -> str:
    """sha256 of a scene's MJCF without its cameras, lights and ``<visual>`` settings: what data files (goal
    sets, checkpoints) made on a scene depend on. Moving a camera does not invalidate them."""
    root = ET.fromstring(xml)
    for parent in list(root.iter()):
        for child in list(parent):
            if child.tag in VISUAL_ONLY:
                parent.remove(child)
    return hashlib.sha256(ET.tostring(root, encoding="unicode").encode()).hexdigest()


def _merge_sections(root: ET.Element) -> None:
    """Merge repeated top-level sections (worldbody, default, ...) that inlining several files produced."""
    seen: dict[str, ET.Element] = {}
    for child in list(root):
        if child.tag in ("compiler", "option", "size", "visual", "statistic"):
            if child.tag in seen:  # a singleton section repeated by an included file: the first one wins
                root.remove(child)
            else:
                seen[child.tag] = child
        elif child.tag in ("worldbody", "asset", "default", "keyframe", "contact", "equality",
                           "actuator", "sensor", "tendon"):
            if child.tag in seen:
                seen[child.tag].extend(list(child))
                root.remove(child)
            else:
                seen[child.tag] = child


# --------------------------------------------------------------------------- extraction


@struct.dataclass
class Features:
    """How the 4 feature points are read off the bar (static index arrays, float weights).

    Attributes:
      layer: (4,) int32 lower node layer of each point.  weight: (4,) interpolation weight toward layer+1.
      plus: (k,) int32 in-layer indices of the +x face nodes.  minus: (k,) of the -x face nodes.
      offset: () marker thickness along the face normal, m.
    """

    layer: jax.Array
    weight: jax.Array
    plus: jax.Array
    minus: jax.Array
    offset: jax.Array


class CompiledScene:
    """MuJoCo's compiled model of a scene, compared by the scene's hash: a static field of :class:`SceneModel`
    equal for two loads of the same scene, so a program jitted with the model as an argument compiles once
    for both (an ``MjModel`` compares by identity).

    ``model`` is an ``MjModel`` or a function that compiles it, called the first time ``.model`` is read (the
    scene of a bar meshed too finely for MuJoCo's C engine to be worth compiling unless asked for)."""

    __slots__ = ("_model", "_build", "scene_hash")

    def __init__(self, model: mujoco.MjModel | Callable[[], mujoco.MjModel], scene_hash: str):
        self._model, self._build = (None, model) if callable(model) else (model, None)
        self.scene_hash = scene_hash

    @property
    def model(self) -> mujoco.MjModel:
        if self._model is None:
            self._model = self._build()
        return self._model

    def __eq__(self, other) -> bool:
        return isinstance(other, CompiledScene) and other.scene_hash == self.scene_hash

    def __hash__(self) -> int:
        return hash(self.scene_hash)


@struct.dataclass
class SceneModel:
    """Everything the JAX engine needs about one scene variant (an immutable pytree).

    Attributes:
      flex: the bar (:class:`mjx_dlo.sim.flex.FlexModel`).
      arm: the Panda's kinematic chain (:class:`mjx_dlo.sim.robot.Arm`).
      features: how feature points are computed (:class:`Features`).
      held_local: (n_held, 3) gripper-held vertices in the TCP frame, m.
      home_q: (7,) the home joint configuration, rad.
      params: the resolved :class:`SceneParams` (static).
      mj_model: the compiled scene with the bar's top layer on the hand (MuJoCo's C engine; held in the static
        field ``compiled``, a :class:`CompiledScene`).
      vert_order: (nvert,) MuJoCo flex vertex index of each JAX vertex (static numpy).
      scene_hash: sha256 of the compiled scene's MJCF (static), for data files made on this scene.
      opt: how a control step follows its path and settles the bar (:class:`mjx_dlo.sim.options.Options`,
        static): ``model.replace(opt=sim.CONVERGED_PATH)``.
    """

    flex: flex.FlexModel
    arm: robot.Arm
    features: Features
    held_local: jax.Array
    home_q: jax.Array
    params: SceneParams = struct.field(pytree_node=False)
    compiled: CompiledScene = struct.field(pytree_node=False)
    vert_order: tuple = struct.field(pytree_node=False)
    scene_hash: str = struct.field(pytree_node=False)
    opt: Options = struct.field(pytree_node=False, default=Options())

    @property
    def mj_model(self) -> mujoco.MjModel:
        return self.compiled.model


def _layer_order(x0: np.ndarray, p: SceneParams) -> np.ndarray:
    """Permutation putting MuJoCo's vertices x0 (nvert, 3) in the JAX order of :func:`rest_positions` (layer by
    layer from the clamp, then by x, then y; the authors' end-face centres last); raises ValueError unless they
    stand there."""
    dz = p.length / (p.layers - 1)
    layer = np.round((x0[:, 2] - x0[:, 2].min()) / dz).astype(int)
    centre = np.zeros(len(x0), bool)
    if p.end_centres:
        centre = np.all(np.isclose(x0[:, :2], BAR_AXIS_XY, atol=1e-9), axis=1) & np.isin(layer, (0, p.layers - 1))
    order = np.lexsort((np.round(x0[:, 1], 6), np.round(x0[:, 0], 6), layer, centre))
    counts = np.bincount(layer[~centre], minlength=p.layers)
    expected = rest_positions(p)
    if len(x0) != len(expected) or not np.allclose(x0[order], expected, atol=1e-9):
        raise ValueError(f"unexpected flex mesh: {len(x0)} vertices, {counts.tolist()} per layer")
    return order


def _flex_model(m: mujoco.MjModel, order: np.ndarray, p: SceneParams) -> flex.FlexModel:
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    inv = np.empty_like(order)
    inv[order] = np.arange(len(order))
    x0 = d.flexvert_xpos[order].copy()
    tets = inv[m.flex_elem.reshape(-1, 4)]
    n_per = p.section_nodes**2
    pinned, held = pinned_ids(p), held_ids(p)
    vertex_layer = flex.vertex_layers(len(order), p.layers, n_per, held)
    by_pair = np.argsort(vertex_layer[tets].min(axis=1), kind="stable")
    tets = tets[by_pair]
    k = _unpack_stiffness(m.flex_stiffness.reshape(-1, 24)[by_pair, :21])
    g = x0[tets[:, flex.TET_EDGES[:, 0]]] - x0[tets[:, flex.TET_EDGES[:, 1]]]
    body = m.flex_vertbodyid[order]
    # pinned vertices sit on the world body: MuJoCo's flexcomp spreads the mass evenly over the vertices
    mass = np.where(body == 0, p.mass / len(order), m.body_mass[body])
    f64 = lambda a: jnp.asarray(a, jnp.float64)  # noqa: E731
    rest_sq = np.sum(g * g, axis=-1)
    regular = not p.end_centres and p.attachment == "top"
    pairs = flex.layer_fields(tets, k, rest_sq, p.layers, n_per, regular, vertex_layer)
    return flex.FlexModel(
        x0=f64(x0),
        tets=jnp.asarray(tets, jnp.int32),
        stiffness=f64(k),
        rest_sq=f64(rest_sq),
        mass=f64(mass),
        gravity=f64(m.opt.gravity),
        damping=f64(m.flex_damping[0]),
        timestep=f64(m.opt.timestep),
        pair_stiffness=f64(pairs["pair_stiffness"]),
        pair_rest_sq=f64(pairs["pair_rest_sq"]),
        pair_root=f64(pairs["pair_root"]),
        pair_edges=pairs["pair_edges"],
        tet_edges=pairs["tet_edges"],
        n_layers=p.layers,
        n_per=n_per,
        pinned_ids=pinned,
        held_ids=held,
    )


def _features(x0: np.ndarray, p: SceneParams) -> Features:
    n_per = p.section_nodes**2
    layer0 = x0[:n_per]
    plus = np.flatnonzero(np.isclose(layer0[:, 0], layer0[:, 0].max()))
    minus = np.flatnonzero(np.isclose(layer0[:, 0], layer0[:, 0].min()))
    u = np.asarray(FEATURE_FRACTIONS) * (p.layers - 1)
    lower = np.minimum(np.floor(u + 1e-9).astype(int), p.layers - 2)
    return Features(
        layer=jnp.asarray(lower, jnp.int32),
        weight=jnp.asarray(u - lower, jnp.float64),
        plus=jnp.asarray(plus, jnp.int32),
        minus=jnp.asarray(minus, jnp.int32),
        offset=jnp.asarray(MARKER_OFFSET, jnp.float64),
    )


def feature_points(sm: SceneModel, x: jax.Array) -> jax.Array:
    """The 4 feature points of the bar at vertex positions x (nvert, 3): (4, 3) world positions, m.

    Each is the midpoint of the +x face's nodes at its height, plus ``MARKER_OFFSET`` along the face
    normal (taken as the unit vector from the -x face's midpoint to the +x face's), interpolated linearly
    between node layers when the height falls between them.
    """
    ft = sm.features
    layers = x[: sm.flex.n_layers * sm.flex.n_per].reshape(sm.flex.n_layers, sm.flex.n_per, 3)

    def on_layer(k):
        lay = layers[k]
        plus, minus = jnp.mean(lay[ft.plus], axis=0), jnp.mean(lay[ft.minus], axis=0)
        normal = (plus - minus) / jnp.linalg.norm(plus - minus)
        return plus + ft.offset * normal

    lo, hi = jax.vmap(on_layer)(ft.layer), jax.vmap(on_layer)(ft.layer + 1)
    return lo + ft.weight[:, None] * (hi - lo)


def _pin(xml: str, p: SceneParams, ids) -> str:
    """The scene MJCF with the bar's vertices ``ids`` (JAX indices) pinned too: they then sit on the world body,
    with no bodies or joints of their own (the vertex masses, stiffness and rest lengths MuJoCo compiles are
    those of the unpinned bar)."""
    root = ET.fromstring(xml)
    _add_pins(root.find(".//flexcomp"), p, ids)
    return ET.tostring(root, encoding="unicode")


#: MuJoCo's arena (``MjData`` memory: stack and constraints) for the scene of a bar meshed more finely than
#: ``flex.PAIR_MAX_PER`` vertices a layer, bytes. MuJoCo's own sizing grows faster than the bar: 1.4 GB for 7 x 7
#: x 129 nodes (115 MB used by ``mj_forward``); for the converged bar (13 x 13 x 193) more than a 20 GB address
#: space holds, where ``mj_forward`` uses 24-140 MB.
FINE_ARENA_BYTES = 1 << 30


def _compile(xml: str, memory: int | None = None) -> tuple[mujoco.MjSpec, mujoco.MjModel]:
    """The scene's spec and compiled model; ``memory``: MuJoCo's arena in bytes (None: MuJoCo's sizing)."""
    try:
        spec = mujoco.MjSpec.from_string(xml)
        if memory is not None:
            spec.memory = memory
        m = spec.compile()
    except Exception as err:  # mujoco raises ValueError with the compiler's message
        raise ValueError(f"MuJoCo could not compile the scene: {err}") from err
    if m.nflex != 1:
        raise ValueError(f"the scene must hold exactly one flex, found {m.nflex}")
    return spec, m


def _vertex_order(m: mujoco.MjModel, p: SceneParams) -> np.ndarray:
    """The JAX order of MuJoCo's flex vertices, from their positions at ``qpos0`` (kinematics only)."""
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    mujoco.mj_flex(m, d)
    return _layer_order(d.flexvert_xpos, p)


def _held_model(xml: str, p: SceneParams, memory: int | None = None) -> tuple[mujoco.MjModel, np.ndarray,
                                                                               mujoco.MjModel]:
    """MuJoCo's scene with the bar's held vertices on the hand (:func:`_attach_to_hand`), the JAX vertex order,
    and the model it was made from (held vertices pinned, the rest of the bar free); ``memory`` as in
    :func:`_compile`."""
    held = list(held_ids(p))
    spec, m_free = _compile(_pin(xml, p, held), memory)
    order = _vertex_order(m_free, p)
    _attach_to_hand(spec, m_free, order[held])
    m_held = spec.compile()
    _copy_rest_geometry(m_free, m_held)
    return m_held, order, m_free


def _skip_collisions(m: mujoco.MjModel) -> None:
    """Disable MuJoCo's collision pass in place when nothing in the scene can collide (no geom or flex with a
    contact type or affinity, no explicit pair): the same dynamics, without the broad phase, whose per-body
    buffers overflow a 1 GB arena on the converged bar (32,617 vertex bodies). A scene that can collide is
    left as it is."""
    if m.npair or np.any(m.geom_contype | m.geom_conaffinity) or np.any(m.flex_contype | m.flex_conaffinity):
        return
    m.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT


def _unpack_stiffness(packed: np.ndarray) -> np.ndarray:
    """The symmetric 6 x 6 edge stiffness (..., 6, 6) of MuJoCo's packed upper triangles (..., 21) (row-major,
    ``numpy.triu_indices(6)``)."""
    iu = np.triu_indices(6)
    k = np.zeros((*packed.shape[:-1], 6, 6))
    k[..., iu[0], iu[1]] = packed
    k[..., iu[1], iu[0]] = packed
    return k


def _copy_rest_geometry(m_free: mujoco.MjModel, m_held: mujoco.MjModel) -> None:
    """Give ``m_held`` (the bar on the hand) the stiffness and rest lengths of ``m_free`` (the bar at rest), in
    place. MuJoCo computes them with the arm at qpos0, not home, where the held vertices are elsewhere; there
    it also turns round the tets that look inverted, so each tet's stiffness is permuted to its vertex order in
    ``m_held``, and each edge's rest length found by its two vertices."""
    old, new = m_free.flex_elem.reshape(-1, 4), m_held.flex_elem.reshape(-1, 4)
    if np.any(np.sort(old, axis=1) != np.sort(new, axis=1)):
        raise RuntimeError("MuJoCo's held scene does not hold the bar's tetrahedra")
    k = m_free.flex_stiffness.reshape(-1, 24).copy()
    edge = {frozenset(e): i for i, e in enumerate(flex.TET_EDGES.tolist())}
    for t in np.flatnonzero(np.any(old != new, axis=1)):
        local = [int(np.flatnonzero(old[t] == v)[0]) for v in new[t]]  # new local vertex -> old local vertex
        perm = [edge[frozenset((local[a], local[b]))] for a, b in flex.TET_EDGES]
        k[t, :21] = _unpack_stiffness(k[t, :21])[np.ix_(perm, perm)][np.triu_indices(6)]
    m_held.flex_stiffness[:] = k.reshape(-1)
    length = {frozenset(e): v for e, v in zip(m_free.flex_edge.tolist(), m_free.flexedge_length0, strict=True)}
    m_held.flexedge_length0[:] = [length[frozenset(e)] for e in m_held.flex_edge.tolist()]


def _checked_held_model(xml: str, p: SceneParams, arm: robot.Arm) -> mujoco.MjModel:
    """:func:`_held_model`'s scene for a :class:`SceneModel` whose ``arm`` was read off the pinned bar: checks that
    the arm's joints sit where that model's addresses say."""
    m_held = _held_model(xml, p, FINE_ARENA_BYTES)[0]
    _skip_collisions(m_held)
    full = robot.arm_from_model(m_held)
    if (full.qpos_adr, full.dof_adr) != (arm.qpos_adr, arm.dof_adr):
        raise RuntimeError("the arm's joints are not where the scene model expects them")
    return m_held


def _attach_to_hand(spec: mujoco.MjSpec, m: mujoco.MjModel, vertices: np.ndarray) -> None:
    """Re-assign the bar's held ``vertices`` (MuJoCo indices, pinned: :func:`_pin`) to the ``hand`` body (rigid
    grasp), in place.

    The vertices are placed in the hand frame where they are with the arm at home.
    """
    d = mujoco.MjData(m)
    arm = robot.arm_from_model(m)
    d.qpos[list(arm.qpos_adr)] = robot.HOME_Q
    mujoco.mj_kinematics(m, d)
    mujoco.mj_flex(m, d)
    hand = m.body("hand").id
    rot, pos = d.xmat[hand].reshape(3, 3), d.xpos[hand]
    fl = spec.flexes[0]
    verts = np.asarray(fl.vert, dtype=float).reshape(-1, 3)
    bodies = list(fl.vertbody)
    for v in vertices:
        bodies[v] = "hand"
        verts[v] = rot.T @ (d.flexvert_xpos[v] - pos)
    fl.vertbody = bodies
    fl.vert = verts.reshape(-1).tolist()


def load(
    params: SceneParams | None = None,
    *,
    scene_path: str | Path | None = None,
    opt: Options | None = None,
    mesh: str | None = None,
    **overrides,
) -> SceneModel:
    """Compile the scene (a variant of it) and extract the JAX model.

    Args:
      params: a :class:`SceneParams`; keyword overrides (``length=1.2, young=0.59e6, ...``) replace fields.
      mesh: the bar's mesh by name (:data:`MESHES`: ``paper``, ``fine``, ``converged``, ``authors``) or ``NxL``; None
        keeps ``params``' ``section_nodes``, ``layers`` and ``end_centres``. ``attachment="authors"`` (a keyword
        override) holds the bar as the authors' scene does (:data:`ATTACHMENTS`).
      scene_path: another scene MJCF (must include a ``dlo.xml`` with a ``<flexcomp>`` and the Panda).
      opt: the control step's options (default :class:`mjx_dlo.sim.options.Options`).
    Raises:
      FileNotFoundError: the MJCF path does not exist.  ValueError: bad parameters or MJCF.
    """
    if opt is not None and not isinstance(opt, Options):
        raise TypeError(f"opt must be a sim.Options, got {type(opt).__name__}")
    base = params or SceneParams()
    if mesh is not None:
        both = sorted({"section_nodes", "layers"} & set(overrides))
        if both:
            raise ValueError(f"give the mesh either by name (mesh={mesh!r}) or by {' and '.join(both)}, not both")
        overrides.update(mesh_overrides(mesh, overrides.get("length", base.length)))
    p = dataclasses.replace(base, **overrides).resolved()
    xml = scene_xml(p, Path(scene_path) if scene_path is not None else None)
    scene_hash = physics_hash(xml)
    if p.attachment != "top":  # the same MJCF, other vertices on the hand
        scene_hash = hashlib.sha256(f"{scene_hash} attachment={p.attachment}".encode()).hexdigest()
    if p.section_nodes**2 <= flex.PAIR_MAX_PER:
        m_held, order, m_free = _held_model(xml, p)
        fm = _flex_model(m_free, order, p)
        arm = robot.arm_from_model(m_held)
        compiled = CompiledScene(m_held, scene_hash)
    else:
        # A bar meshed this finely is read off a compile with every vertex pinned: MuJoCo's stiffness and rest
        # geometry without a free bar's 3 dofs per vertex, for which MuJoCo's compile and data take minutes and
        # gigabytes. The scene with the bar free is compiled when first asked for (SceneModel.mj_model).
        _, m_bar = _compile(_pin(xml, p, range(len(rest_positions(p)))))
        order = _vertex_order(m_bar, p)
        fm = _flex_model(m_bar, order, p)
        # The bar's free vertices (3 slide joints each) come before the arm in the scene with the bar free.
        shift = 3 * (fm.x0.shape[0] - len(fm.pinned_ids) - len(fm.held_ids))
        arm = robot.arm_from_model(m_bar)
        arm = arm.replace(qpos_adr=tuple(a + shift for a in arm.qpos_adr),
                          dof_adr=tuple(a + shift for a in arm.dof_adr))
        compiled = CompiledScene(functools.partial(_checked_held_model, xml, p, arm), scene_hash)

    home = np.asarray(robot.HOME_Q)
    tcp_pos, tcp_rot = robot.tcp_pose(arm, jnp.asarray(home))
    if held_ids(p, np.asarray(tcp_rot)) != fm.held_ids:
        raise RuntimeError("the TCP's orientation at home is not the one the held vertices were chosen for")
    held_world = np.asarray(fm.x0)[fm.held]
    held_local = (held_world - np.asarray(tcp_pos)) @ np.asarray(tcp_rot)
    return SceneModel(
        flex=fm,
        arm=arm,
        features=_features(np.asarray(fm.x0), p),
        held_local=jnp.asarray(held_local),
        home_q=jnp.asarray(home),
        params=p,
        compiled=compiled,
        vert_order=tuple(int(i) for i in order),
        scene_hash=scene_hash,
        opt=opt if opt is not None else Options(),
    )


def rigid_arm_model(scene_path: str | Path | None = None) -> mujoco.MjModel:
    """The scene without the bar: the rigid Panda alone (for checking kinematics against MJX)."""
    spec = mujoco.MjSpec.from_string(scene_xml(SceneParams().resolved(), scene_path))
    for fl in list(spec.flexes):
        spec.delete(fl)
    for body in list(spec.bodies):
        if body.name.startswith("dlo_"):
            spec.delete(body)
    return spec.compile()


def held_positions(sm: SceneModel, tcp_pos: jax.Array, tcp_rot: jax.Array) -> jax.Array:
    """World positions (n_held, 3) of the gripper-held vertices for a TCP at tcp_pos (3,), tcp_rot (3, 3)."""
    return tcp_pos + sm.held_local @ tcp_rot.T


__all__ = [
    "SceneParams",
    "SceneModel",
    "Features",
    "load",
    "scene_xml",
    "feature_points",
    "held_positions",
    "rigid_arm_model",
]
