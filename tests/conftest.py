"""Shared fixtures: the default scene is compiled once per test session."""

from __future__ import annotations

import pytest

from mjx_dlo import sim


@pytest.fixture(scope="session")
def model():
    """The paper's scene (Panda + 1.03 m foam bar), ``sim.load()``."""
    return sim.load()
