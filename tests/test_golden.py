"""The golden regression (``tests/golden.py``): results may change only together with SIM_VERSION."""

from __future__ import annotations

import numpy as np
import pytest

from mjx_dlo import sim
from mjx_dlo.version import SIM_VERSION
from tests import golden


def check(points: np.ndarray, recorded_version: int, recorded: np.ndarray) -> None:
    """Raise AssertionError, saying what to do, when ``points`` moved from the golden file's ``recorded``
    points while SIM_VERSION is the version that recorded them, or when the version moved without the file."""
    if recorded_version != SIM_VERSION:
        raise AssertionError(f"SIM_VERSION is {SIM_VERSION} but tests/data/golden.npz was made by version "
                             f"{recorded_version}: rewrite it with python -m tests.golden")
    moved = float(np.max(np.abs(points - recorded)))
    if moved > golden.TOL:
        raise AssertionError(f"the settled feature points moved by {moved:.3g} m (> {golden.TOL:g} m) while "
                             f"SIM_VERSION stayed {SIM_VERSION}: bump it in mjx_dlo/version.py and rewrite "
                             f"tests/data/golden.npz with python -m tests.golden")


@pytest.fixture(scope="module")
def recorded():
    return golden.read()


def test_settled_points_match_the_golden_file(model, recorded):
    """The golden paths' settled points equal the stored ones within 1e-9 m under the stored SIM_VERSION. The
    paths' control steps, eager calls of ``sim.move_tcp_batch``, compile one program between them."""
    version, pts = recorded
    programs = sim.move_tcp_batch._cache_size()
    check(golden.settle_paths(model), version, pts)
    assert sim.move_tcp_batch._cache_size() == programs + 1


def test_a_moved_result_fails_the_check(recorded):
    """A simulator whose settled shapes move (a bar 1% stiffer, as a change in the elastic forces would
    make it) fails the check with the instruction to bump SIM_VERSION, and a bumped version without a new
    file fails too."""
    version, pts = recorded
    moved = golden.settle_paths(sim.load(young=2.5e6 * 1.01))
    assert np.max(np.abs(moved - pts)) > 100 * golden.TOL
    with pytest.raises(AssertionError, match="bump it"):
        check(moved, version, pts)
    with pytest.raises(AssertionError, match="rewrite it"):
        check(pts, version + 1, pts)
