"""Ctrl-C for the commands: SIGINT raises KeyboardInterrupt, and is remembered.

Python drops an exception raised inside a garbage-collection callback or a
finaliser (it prints ``Exception ignored in ...`` with a traceback and goes
on), and JAX runs such a callback, so a Ctrl-C landing there was lost and an
interrupted sweep ran to its end and exited 0. While :func:`handling` is
active the signal is also recorded, a dropped KeyboardInterrupt is not
printed, the long jobs call :func:`check` between chunks and optimiser steps,
and :func:`jaxmpc.cli.main` calls it once the job returns.
"""

import contextlib
import signal
import sys
import threading

__all__ = ["handling", "check"]

_requested = threading.Event()


def _on_sigint(signum, frame):
    _requested.set()
    raise KeyboardInterrupt


@contextlib.contextmanager
def handling():
    """Install the SIGINT handler for the block, and an unraisable-exception hook that is silent about the
    KeyboardInterrupts Python drops (outside the main thread, where Python allows no handler, do nothing);
    a SIGINT recorded in the block is forgotten when it ends."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    _requested.clear()
    previous_hook = sys.unraisablehook

    def hook(unraisable):
        if not (unraisable.exc_type is not None and issubclass(unraisable.exc_type, KeyboardInterrupt)):
            previous_hook(unraisable)

    previous = signal.signal(signal.SIGINT, _on_sigint)
    sys.unraisablehook = hook
    try:
        yield
    finally:
        # The record belongs to this block: a later block, or a job run without one (a test calling
        # run(args) directly), must not see it.
        _requested.clear()
        signal.signal(signal.SIGINT, previous)
        sys.unraisablehook = previous_hook


def check(*_):
    """Raise KeyboardInterrupt if a SIGINT came since :func:`handling` began (any arguments are ignored, so it
    serves as a per-chunk or per-step callback)."""
    if _requested.is_set():
        raise KeyboardInterrupt
