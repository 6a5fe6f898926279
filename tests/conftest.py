"""Shared fixtures: the default scene is compiled once per test session."""

from __future__ import annotations

import gc
import os

import jax
import pytest

from mjx_dlo import sim


@pytest.fixture(scope="session")
def model():
    """The paper's scene (Panda + 1.03 m foam bar), ``sim.load()``."""
    return sim.load()


@pytest.fixture(scope="module", autouse=True)
def _release_compiled_programs():
    """Free each test module's compiled programs when it ends.

    XLA's CPU backend maps every compiled program's kernels into memory separately: one control step
    (``jit(vmap(sim.move_tcp))``) adds about 2,200 memory mappings and ``move_tcp_batch`` 2,900 more
    (``/proc/self/maps``). Kept for the whole suite, they passed Linux's default limit
    (``vm.max_map_count`` = 65,530), and the JIT aborted the run. ``jax.clear_caches`` releases them.
    """
    yield
    jax.clear_caches()
    gc.collect()


@pytest.fixture(scope="module")
def compile_cache(request):
    """JAX's persistent compilation cache in .pytest_cache (the same programs compile in several tests).

    One folder per pytest-xdist worker: without a size limit JAX writes its cache files unlocked, so a worker
    could read another's half-written file."""
    from jax.experimental.compilation_cache import compilation_cache as cc

    folder = str(request.config.cache.mkdir("jax-compile" + os.environ.get("PYTEST_XDIST_WORKER", "")))
    old = jax.config.jax_compilation_cache_dir
    jax.config.update("jax_compilation_cache_dir", folder)
    cc.reset_cache()
    yield folder
    jax.config.update("jax_compilation_cache_dir", old)
    cc.reset_cache()
