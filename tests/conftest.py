"""Shared fixtures: the default scene is compiled once per pytest run and shared by every test module.

The tests compile with LLVM's optimisations off (``--xla_backend_optimization_level=0``, unless ``XLA_FLAGS``
already sets a level). Most of the suite's time is XLA compiling control steps, and about half of that is
LLVM optimising the kernels: a packed control step (``sim.move_tcp_batch``) compiles in 26 s instead of 58 s,
and runs its one step in 0.18 s instead of 0.12 s (``benchmarks/RESULTS.md``, "Compilation and the test
suite"). The HLO programs, XLA's own optimisation passes and the IEEE arithmetic are the same; the runtime
paths that users run at full optimisation are the benchmarks' business. Subprocesses inherit it (see
``two_host_devices``).
"""

from __future__ import annotations

import gc
import os

TEST_XLA_FLAGS = "--xla_backend_optimization_level=0"
if "--xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {TEST_XLA_FLAGS}".strip()

import jax  # noqa: E402  (after XLA_FLAGS: the backend reads them once, when it starts)
import pytest  # noqa: E402

from mjx_dlo import sim  # noqa: E402


@pytest.fixture(scope="session")
def two_host_devices() -> str:
    """``XLA_FLAGS`` for a subprocess with 2 host devices, on top of the suite's own flags."""
    return f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count=2".strip()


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
