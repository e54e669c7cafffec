"""Shared pytest set-up.

float64 is on for the whole suite: most tests compare against Pinocchio, TSID
and OSQP in double precision. Tests of float32 behaviour pass float32 arrays
explicitly.

JAX's persistent compilation cache is off: XLA:CPU (jaxlib 0.10.2) aborted
the whole test process while serialising a closed-loop gradient executable
into it, and CI starts from an empty cache, so it would only add writes.
Compiled programs are shared through module-scoped fixtures instead.

XLA compiles with most of its optimisations off (``JAX_DISABLE_MOST_OPTIMIZATIONS``,
set here for this process and the child processes tests start): the suite's
programs run for milliseconds to seconds but take up to minutes to compile,
and on CI's two cores this halves the suite (a closed-loop and QP-batch
subset: 890 s -> 464 s, 2026-12-17). What users run at its defaults compiles
fully: the default walk and the float32 tuning (``test_commands.py``'s
``user_env``) and the float32 QP comparison. The setting once showed a real
defect (the lowest foot's derivative, see ``frames.lowest_foot_height``).

Every module's compiled programs are dropped when the module ends
(``jax.clear_caches``): the jitted library functions keep each executable
they compile. Without it the test process held 7.2 GB after 15 % of the
suite and kept growing (CI's 24 GB machine aborted it near the end); with it,
5.8 GB at 30 % and 8.2 GB at the tuning modules (2026-12-17). The freed
memory stayed in the process until glibc's ``malloc_trim`` gave it back (a
closed-loop program: 1750 MB compiled, 1740 MB after ``clear_caches``, 501 MB
after the trim), which matters with ``make test``'s two workers: their
processes and the commands they start held up to 18.6 GB together.
"""

import contextlib
import ctypes
import gc
import importlib.util
import os

os.environ.setdefault("JAX_DISABLE_MOST_OPTIMIZATIONS", "1")

import jax  # noqa: E402
import pytest  # noqa: E402

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_enable_compilation_cache", False)


def _release_freed_memory():
    """Hands the C heap's free pages back to the system (glibc's ``malloc_trim``; a no-op elsewhere), so
    that the memory of dropped executables does not stay in the worker's resident set."""
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass


@pytest.fixture(autouse=True, scope="module")
def _drop_compiled_programs():
    """Frees the executables a test module compiled once its own fixtures are gone."""
    yield
    jax.clear_caches()
    gc.collect()
    _release_freed_memory()


@contextlib.contextmanager
def _optimisations(disabled: bool):
    previous = jax.config.read("jax_disable_most_optimizations")
    jax.config.update("jax_disable_most_optimizations", disabled)
    try:
        yield
    finally:
        jax.config.update("jax_disable_most_optimizations", previous)


@pytest.fixture(scope="session")
def xla_optimisations():
    """``with xla_optimisations(disabled):`` compiles the block with most of XLA's optimisations off (True)
    or all of them on (False), then restores the suite's setting."""
    return _optimisations


def load_experiment(name: str):
    """The script ``experiments/<name>.py`` as a module (the folder is not a package)."""
    path = os.path.join(os.path.dirname(__file__), "..", "experiments", f"{name}.py")
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
