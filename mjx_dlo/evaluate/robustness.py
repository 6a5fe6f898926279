"""The paper's robustness bars as scene variants, evaluated with MultiAC6 trained on the default bar.

The paper tested seven real foam bars (``paper.ROBUSTNESS``): materials M1-M4 with square 5 x 5 cm sections and
M5, a cylinder of 6.5 cm diameter. The scene's bar is a tetrahedral grid of square section
(:class:`mjx_dlo.sim.scene.SceneParams` has ``width``, no round section), so M5 is simulated as the square of equal
area: side 6.5 cm * sqrt(pi) / 2 = 5.76 cm (the same axial stiffness and weight; its bending stiffness is
pi/3 = 1.05 times the cylinder's). Every variant keeps the simulated bar's density (0.2 kg per 1.03 m of a
5 x 5 cm section), Poisson's ratio and damping; goals are generated on each variant.
"""

from __future__ import annotations

import dataclasses
import math

from mjx_dlo import sim
from mjx_dlo.evaluate import paper
from mjx_dlo.sim.scene import SceneModel

#: Side of the square section with the area of the M5 cylinder (6.5 cm diameter), m.
M5_SQUARE_WIDTH = 0.065 * math.sqrt(math.pi) / 2
#: The simulated (training) bar: section side, m; mass per metre, kg/m.
WIDTH, LINEAR_DENSITY = 0.05, 0.2 / 1.03


@dataclasses.dataclass(frozen=True)
class Variant:
    """One bar of the robustness table.

    Attributes:
      name: material (``M1`` ... ``M5``, or ``train`` for the simulated training bar).
      young_mpa: Young's modulus, MPa.  length: m.  width: side of the simulated square section, m.
      section: the real bar's section, in words.  paper_successes, paper_n: the paper's result (None: none).
    """

    name: str
    young_mpa: float
    length: float
    width: float = WIDTH
    section: str = "square 5 cm"
    paper_successes: int | None = None
    paper_n: int | None = None

    @property
    def key(self) -> str:
        """``M1-0.8`` etc."""
        return f"{self.name}-{self.length:g}"

    @property
    def mass(self) -> float:
        """kg, at the training bar's density."""
        return LINEAR_DENSITY * self.length * (self.width / WIDTH) ** 2

    def model(self, base: SceneModel | None = None) -> SceneModel:
        """The scene with this bar (``sim.load(length=..., young=..., width=..., mass=...)``), meshed and held as
        ``base``'s bar (default the paper's mesh and grasp), its layer spacing kept."""
        kw = {}
        if base is not None:
            p = base.params
            kw = {"section_nodes": p.section_nodes, "end_centres": p.end_centres, "attachment": p.attachment,
                  "layers": max(3, round((p.layers - 1) * self.length / p.length) + 1)}
        return sim.load(length=self.length, young=self.young_mpa * 1e6, width=self.width, mass=self.mass, **kw)

    def fields(self) -> dict:
        """The variant's columns in the robustness table."""
        simulated = "square 5 cm" if self.width == WIDTH else (
            f"square {100 * self.width:.2f} cm (area of the {self.section})")
        paper_sr = None if self.paper_n is None else self.paper_successes / self.paper_n
        return {"name": self.name, "variant": self.key, "young_mpa": self.young_mpa, "length": self.length,
                "width_m": self.width, "mass_kg": self.mass, "section": simulated, "paper_sr": paper_sr,
                "paper_successes": self.paper_successes, "paper_n": self.paper_n}


def _from_paper(row) -> Variant:
    name, ym, _stiffness, length, section, ok, n = row
    width = M5_SQUARE_WIDTH if section.startswith("cylinder") else WIDTH
    return Variant(name, ym, length, width, section, ok, n)


VARIANTS = tuple(_from_paper(r) for r in paper.ROBUSTNESS)
#: The bar the agents were trained on, as a reference row.
TRAINING_BAR = Variant("train", 2.5, 1.03, section="square 5 cm")


def select(names=None) -> list[Variant]:
    """Variants by key (``M1-0.8``) or material (``M1``: all its lengths); all by default."""
    if not names:
        return list(VARIANTS)
    out = []
    for n in names:
        hit = [v for v in VARIANTS if n in (v.key, v.name)]
        if not hit:
            raise ValueError(f"unknown bar variant {n!r}; choose from {', '.join(v.key for v in VARIANTS)} or a "
                             f"material {sorted({v.name for v in VARIANTS})}")
        out += [v for v in hit if v not in out]
    return out
