"""Compiled programs: JAX's persistent cache, a notice while compiling, one executable per shape.

Compiling the closed loop takes tens of seconds on a CPU. Three things make
that bearable:

* JAX's persistent compilation cache keeps compiled programs on disk, so a
  second run of the same command loads them. :func:`enable_persistent_cache`
  turns it on; the ``jaxmpc`` command line calls it at start-up (library
  functions never change JAX's global configuration). The folder is
  ``$JAXMPC_CACHE_DIR``, else ``$XDG_CACHE_HOME/jaxmpc/jax`` (default
  ``~/.cache/jaxmpc/jax``); ``JAXMPC_CACHE=off`` turns it off.
* :func:`notice` prints one line, ``compiling WHAT ...``, on stderr when a
  compilation takes longer than a second, and its time when it ends, so a
  user is never left looking at a silent terminal.
* :func:`compiled` compiles a jitted function ahead of time for its
  arguments' shapes, once per process: later calls with arguments of the same
  structure, shapes, dtypes and placement get the same executable back.

Public names:
  CACHE_DIR_ENV, CACHE_SWITCH_ENV    the environment variables above.
  default_cache_dir()                the folder the cache uses by default.
  enable_persistent_cache(path)      turn JAX's persistent cache on (or not).
  cpu_dispatch()                     JAX's CPU dispatch in this process, async or sync.
  check_dispatch(wanted)             raise unless it is ``wanted``.
  notice(what, after)                the compile notice, as a context manager.
  compiled(jitted, *args, what)      ``(executable, seconds)``, cached per process.
"""

import contextlib
import os
import sys
import threading
import time

import jax
import numpy as np

__all__ = ["CACHE_DIR_ENV", "CACHE_SWITCH_ENV", "default_cache_dir", "enable_persistent_cache", "cpu_dispatch", "check_dispatch",
           "notice", "compiled"]

CACHE_DIR_ENV = "JAXMPC_CACHE_DIR"
"""Environment variable naming the persistent cache's folder."""
CACHE_SWITCH_ENV = "JAXMPC_CACHE"
"""Environment variable that turns the persistent cache off when set to ``off`` (or ``0``)."""


def default_cache_dir() -> str:
    """``$JAXMPC_CACHE_DIR``, else ``$XDG_CACHE_HOME/jaxmpc/jax`` (``~/.cache/jaxmpc/jax``)."""
    if os.environ.get(CACHE_DIR_ENV):
        return os.environ[CACHE_DIR_ENV]
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "jaxmpc", "jax")


def enable_persistent_cache(path: str = None):
    """Turn JAX's persistent compilation cache on, in ``path`` (default :func:`default_cache_dir`).

    Programs that compile in under a second are not stored. Nothing is
    changed when ``JAXMPC_CACHE`` is ``off``/``0``, or when JAX's own
    ``JAX_COMPILATION_CACHE_DIR`` already names a folder.

    Returns:
      the cache folder in use, or None when the cache stays off.
    """
    if os.environ.get(CACHE_SWITCH_ENV, "").lower() in ("off", "0", "false", "no"):
        return None
    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return os.environ["JAX_COMPILATION_CACHE_DIR"]
    path = path or default_cache_dir()
    os.makedirs(path, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return path


def cpu_dispatch() -> str:
    """JAX's CPU dispatch in this process: ``"async"`` (its default) or ``"sync"``."""
    return "async" if jax.config.read("jax_cpu_enable_async_dispatch") else "sync"


def check_dispatch(wanted: str):
    """Raise ``ValueError`` unless JAX dispatches as ``wanted`` (``"async"`` or ``"sync"``): the setting
    takes effect only before JAX starts, which the command line sees to."""
    if wanted != cpu_dispatch():
        raise ValueError(f"--dispatch {wanted} must be chosen before JAX starts (this JAX dispatches {cpu_dispatch()}): "
                         "the command line does so")


@contextlib.contextmanager
def notice(what: str, after: float = 1.0, stream=None):
    """Print ``compiling WHAT ...`` on ``stream`` (default stderr) if the block runs longer than
    ``after`` seconds, then the seconds it took when it ends."""
    stream = sys.stderr if stream is None else stream
    shown = threading.Event()
    t0 = time.perf_counter()

    def show():
        shown.set()
        print(f"compiling {what} ...", end="", file=stream, flush=True)

    timer = threading.Timer(after, show)
    timer.daemon = True
    timer.start()
    try:
        yield
    finally:
        timer.cancel()
        if shown.is_set():
            print(f" {time.perf_counter() - t0:.1f} s", file=stream, flush=True)


_EXECUTABLES = {}


def _signature(x):
    sharding = getattr(x, "sharding", None)
    return np.shape(x), jax.numpy.result_type(x), sharding if getattr(x, "committed", False) else None


def compiled(jitted, *args, what: str = "a program", **static):
    """``jitted`` compiled for ``args`` (and the static keyword arguments ``static``), once per process.

    Args:
      jitted: a ``jax.jit``-ed function.
      *args: its arguments (only their structure, shapes, dtypes and
        placement matter).
      what: what is compiled, for the notice (``"the closed loop (4 robots)"``).
      **static: its static keyword arguments.

    Returns:
      ``(executable, seconds)``: call the executable with ``args`` of the same
      signature; ``seconds`` is the compile time, 0.0 when the executable was
      already in this process.
    """
    leaves, treedef = jax.tree_util.tree_flatten(args)
    key = (jitted, treedef, tuple(_signature(x) for x in leaves), tuple(sorted(static.items())))
    if key in _EXECUTABLES:
        return _EXECUTABLES[key], 0.0
    t0 = time.perf_counter()
    with notice(what):
        executable = jitted.lower(*args, **static).compile()
    _EXECUTABLES[key] = executable
    return executable, time.perf_counter() - t0
