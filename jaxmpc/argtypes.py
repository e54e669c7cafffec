"""Argument types of the command lines (``jaxmpc`` and its subcommands).

Each is an ``argparse`` ``type=``: it returns the parsed value or raises
``argparse.ArgumentTypeError`` with what was given and what is allowed, which
``argparse`` turns into a one-line error and exit status 2.

Public names:
  positive(kind)       a number of ``kind`` (int or float), finite and > 0.
  positive_int, positive_float   ``positive(int)``, ``positive(float)``.
  positive_ints        comma-separated integers >= 1, as a list.
  names(allowed)       comma-separated names from ``allowed``, as a list.
  choice(names, what)  one name from ``names``.
"""

import argparse
import math

__all__ = ["positive", "positive_int", "positive_float", "positive_ints", "names", "choice"]


def positive(kind):
    """The type of a finite ``kind`` (``int`` or ``float``) greater than 0."""
    what = "a positive integer" if kind is int else "a positive number"

    def parse(text):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}")
        if not value > 0 or not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}")
        return value

    parse.__name__ = f"positive_{kind.__name__}"
    return parse


positive_int = positive(int)
positive_float = positive(float)


def positive_ints(text):
    """Comma-separated integers >= 1 (``'1,16,256'``), as a list."""
    try:
        values = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        values = []
    if not values or min(values) < 1:
        raise argparse.ArgumentTypeError(f"must be comma-separated positive integers, got {text!r}")
    return values


def names(allowed):
    """The type of a comma-separated list of names from ``allowed``."""

    def parse(text):
        given = [x.strip() for x in text.split(",") if x.strip()]
        if not given or any(x not in allowed for x in given):
            raise argparse.ArgumentTypeError(f"choose from {', '.join(allowed)} (comma-separated), got {text!r}")
        return given

    return parse


def choice(allowed, what):
    """The type of one name from ``allowed``; ``what`` names the thing in the error (``'gait'``)."""

    def parse(text):
        if text not in allowed:
            raise argparse.ArgumentTypeError(f"unknown {what} {text!r}; choose one of {', '.join(allowed)}")
        return text

    return parse
