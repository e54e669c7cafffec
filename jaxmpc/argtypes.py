"""Argument types of the command lines (``jaxmpc`` and the scripts in ``experiments/``).

Each is an ``argparse`` ``type=``: it returns the parsed value or raises
``argparse.ArgumentTypeError`` with what was given and what is allowed, which
``argparse`` turns into a one-line error naming the flag, and exit status 2.
None of them imports JAX, so the command line parses (and answers
``--help``) at once.

Public names:
  positive(kind, infinite=False)   a number of ``kind`` (int or float), > 0 and finite (or ``inf``).
  positive_int, positive_float   ``positive(int)``, ``positive(float)``.
  positive_or_inf       ``positive(float, infinite=True)``: a bound that ``inf`` lifts.
  at_least(kind, low)   a finite number >= low.
  even(low)             an even integer >= low (a batch of antithetic pairs).
  multiple(step)        a positive integer multiple of step (an iteration budget).
  positive_ints         comma-separated integers >= 1, as a list.
  counts                comma-separated integers >= 0, as a list.
  names(allowed)        comma-separated names from ``allowed``, as a list.
  choice(names, what)   one name from ``names``.
  values                a value list: a,b,c or lin:A:B:N or log:A:B:N.
  pair                  two comma-separated finite numbers.
  interval              ``T0,T1`` with T0 < T1, both >= 0 (a time window).
  low_high              ``LOW,HIGH`` with LOW <= HIGH (a range).
  seeds                 ``N`` (0..N-1) or ``A:B`` (A..B-1), as a range.
  parameter             ``NAME=VALUES`` or ``NAME=uniform:A:B`` (a swept leaf).
  assignment            ``PATH=VALUE[,VALUE...]``.
  kind_sizes(kinds)     ``KIND=SIZES`` with KIND one of ``kinds``.
  numbers(n)            ``n`` comma-separated finite numbers.
  weights(n)            ``n`` comma-separated non-negative numbers.
  output_path(suffix)   a file path (ending in ``suffix``) whose folder can be made.
"""

import argparse
import math
import os

import numpy as np

__all__ = [
    "positive",
    "positive_int",
    "positive_float",
    "positive_or_inf",
    "at_least",
    "even",
    "multiple",
    "positive_ints",
    "counts",
    "names",
    "choice",
    "values",
    "pair",
    "interval",
    "low_high",
    "numbers",
    "seeds",
    "parameter",
    "assignment",
    "kind_sizes",
    "weights",
    "output_path",
    "DISTRIBUTIONS",
]

DISTRIBUTIONS = ("uniform", "loguniform")
"""Distributions of a random swept parameter."""


def _fail(message):
    raise argparse.ArgumentTypeError(message)


def positive(kind, infinite=False):
    """The type of a finite ``kind`` (``int`` or ``float``) greater than 0; with ``infinite``, ``inf`` too."""
    what = "a positive integer" if kind is int else "a positive number" + (" or inf" if infinite else "")

    def parse(text):
        try:
            value = kind(text)
        except ValueError:
            _fail(f"must be {what}, got {text!r}")
        if not value > 0 or not (math.isfinite(value) or infinite):
            _fail(f"must be {what}, got {text!r}")
        return value

    parse.__name__ = f"positive_{kind.__name__}" + ("_or_inf" if infinite else "")
    return parse


positive_int = positive(int)
positive_float = positive(float)
positive_or_inf = positive(float, infinite=True)


def at_least(kind, low):
    """The type of a finite ``kind`` (int or float) greater than or equal to ``low``."""

    def parse(text):
        try:
            value = kind(text)
        except ValueError:
            _fail(f"must be a number >= {low}, got {text!r}")
        if not (value >= low and math.isfinite(value)):
            _fail(f"must be a number >= {low}, got {text!r}")
        return value

    return parse


def even(low):
    """The type of an even integer greater than or equal to ``low``.

    Batches of antithetic pairs (``sims.tuning.Batch``) hold an even number
    of robots.
    """

    def parse(text):
        try:
            value = int(text)
        except ValueError:
            _fail(f"must be an even integer >= {low}, got {text!r}")
        if value < low or value % 2:
            _fail(f"must be an even integer >= {low} (antithetic pairs), got {text!r}")
        return value

    parse.__name__ = f"even_at_least_{low}"
    return parse


def multiple(step):
    """The type of a positive integer multiple of ``step`` (an ADMM iteration budget, a multiple of its
    ``check_every``)."""

    def parse(text):
        try:
            value = int(text)
        except ValueError:
            _fail(f"must be a positive multiple of {step}, got {text!r}")
        if value < step or value % step:
            _fail(f"must be a positive multiple of {step}, got {text!r}")
        return value

    parse.__name__ = f"multiple_of_{step}"
    return parse


def _int_list(text, low, what):
    try:
        parsed = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        parsed = []
    if not parsed or min(parsed) < low:
        _fail(f"must be comma-separated {what}, got {text!r}")
    return parsed


def positive_ints(text):
    """Comma-separated integers >= 1 (``'1,16,256'``), as a list."""
    return _int_list(text, 1, "positive integers")


def counts(text):
    """Comma-separated integers >= 0 (``'8,0'``), as a list."""
    return _int_list(text, 0, "integers >= 0")


def names(allowed):
    """The type of a comma-separated list of names from ``allowed``."""

    def parse(text):
        given = [x.strip() for x in text.split(",") if x.strip()]
        if not given or any(x not in allowed for x in given):
            _fail(f"choose from {', '.join(allowed)} (comma-separated), got {text!r}")
        return given

    return parse


def choice(allowed, what):
    """The type of one name from ``allowed``; ``what`` names the thing in the error (``'gait'``)."""

    def parse(text):
        if text not in allowed:
            _fail(f"unknown {what} {text!r}; choose one of {', '.join(allowed)}")
        return text

    return parse


def values(text):
    """A value list: ``a,b,c``, ``lin:a:b:n`` (evenly spaced) or ``log:a:b:n`` (geometrically, 0 < a, b)."""
    parts = text.split(":")
    try:
        if parts[0] in ("lin", "log") and len(parts) == 4:
            a, b, n = float(parts[1]), float(parts[2]), int(parts[3])
            if n < 1 or not (math.isfinite(a) and math.isfinite(b)) or (parts[0] == "log" and (a <= 0 or b <= 0)):
                raise ValueError
            # NumPy's spacing, to the bit: a sweep's run ids hash these values.
            return (np.linspace if parts[0] == "lin" else np.geomspace)(a, b, n).tolist()
        if len(parts) == 1:
            parsed = [float(v) for v in text.split(",") if v.strip()]
            if parsed and all(math.isfinite(v) for v in parsed):
                return parsed
    except ValueError:
        pass
    _fail(f"values must be a,b,c or lin:A:B:N or log:A:B:N (0 < A, B for log), got {text!r}")


def pair(text):
    """Two comma-separated finite numbers, as a tuple."""
    try:
        parsed = tuple(float(v) for v in text.split(","))
    except ValueError:
        parsed = ()
    if len(parsed) != 2 or not all(math.isfinite(v) for v in parsed):
        _fail(f"must be two comma-separated numbers, got {text!r}")
    return parsed


def interval(text):
    """``T0,T1`` with ``0 <= T0 < T1`` (a time window [s])."""
    t0, t1 = pair(text)
    if not 0 <= t0 < t1:
        _fail(f"must be T0,T1 with 0 <= T0 < T1 [s], got {text!r}")
    return t0, t1


def low_high(text):
    """``LOW,HIGH`` with ``LOW <= HIGH`` (a range; a negative LOW is written ``--flag=-0.2,0.3``)."""
    lo, hi = pair(text)
    if lo > hi:
        _fail(f"must be LOW,HIGH with LOW <= HIGH, got {text!r}")
    return lo, hi


def seeds(text):
    """``N`` (seeds 0..N-1) or ``A:B`` (seeds A..B-1), as a range."""
    try:
        bounds = [int(x) for x in text.split(":")]
    except ValueError:
        bounds = []
    if len(bounds) == 1 and bounds[0] >= 1:
        return range(bounds[0])
    if len(bounds) == 2 and 0 <= bounds[0] < bounds[1]:
        return range(*bounds)
    _fail(f"seeds are N (a positive count) or A:B with 0 <= A < B, got {text!r}")


def parameter(text):
    """``NAME=VALUES`` (a grid, :func:`values`) or ``NAME=uniform:A:B`` / ``NAME=loguniform:A:B`` (random).

    Returns ``("grid", name, values)`` or ``("random", name, (low, high, distribution))``.
    """
    name, sep, spec = text.partition("=")
    if not sep or not name.strip():
        _fail(f"a parameter is NAME=VALUES (e.g. footsteps.k_feedback=lin:0:0.1:11), got {text!r}")
    parts = spec.split(":")
    if parts[0] in DISTRIBUTIONS:
        try:
            low, high = float(parts[1]), float(parts[2])
        except (IndexError, ValueError):
            low = high = None
        if len(parts) != 3 or low is None:
            _fail(f"a random parameter is NAME={parts[0]}:LOW:HIGH, got {text!r}")
        return "random", name.strip(), (low, high, parts[0])
    return "grid", name.strip(), values(spec)


def assignment(text):
    """``PATH=VALUE`` or ``PATH=V1,V2,...``: ``(path, number or list)``."""
    path, sep, value = text.partition("=")
    if not sep or not path.strip():
        _fail(f"must be PATH=VALUE (e.g. footsteps.k_feedback=0.1), got {text!r}")
    try:
        numbers = [float(x) for x in value.split(",")]
    except ValueError:
        _fail(f"VALUE must be a number or comma-separated numbers, got {value!r}")
    if not all(math.isfinite(x) for x in numbers):
        _fail(f"VALUE must be finite, got {value!r}")
    return path.strip(), numbers[0] if len(numbers) == 1 else numbers


def kind_sizes(kinds):
    """The type of ``KIND=SIZES``: KIND one of ``kinds`` (names, or a dict of them), SIZES as for
    :func:`values`, each >= 0. Returns ``(kind, sizes)``."""

    def parse(text):
        name, sep, rest = text.partition("=")
        name = name.strip()
        if not sep or name not in kinds:
            _fail(f"a disturbance is KIND=SIZES with KIND one of {', '.join(kinds)}, got {text!r}")
        sizes = values(rest)
        if min(sizes) < 0:
            _fail(f"disturbance {name!r}: sizes must not be negative, got {rest!r}")
        return name, tuple(sizes)

    return parse


def numbers(n, non_negative=False):
    """The type of ``n`` comma-separated finite numbers (``non_negative``: each >= 0), as a tuple."""
    kind = "non-negative numbers" if non_negative else "numbers"

    def parse(text):
        try:
            parsed = tuple(float(x) for x in text.split(","))
        except ValueError:
            parsed = ()
        if len(parsed) != n or not all(math.isfinite(x) and (x >= 0 or not non_negative) for x in parsed):
            _fail(f"must be {n} comma-separated {kind}, got {text!r}")
        return parsed

    return parse


def weights(n):
    """The type of ``n`` comma-separated non-negative finite numbers, as a tuple."""
    return numbers(n, non_negative=True)


def output_path(suffix=""):
    """The type of a file to write: it must end in ``suffix``, and its folder must exist or be creatable
    (it is not created here). ``''`` means none and is returned as ``None``."""

    def parse(text):
        if text == "":
            return None
        if suffix and not text.endswith(suffix):
            _fail(f"must name a {suffix} file, got {text!r}")
        folder = os.path.dirname(os.path.abspath(text))
        while not os.path.exists(folder):
            folder = os.path.dirname(folder)
        if not os.path.isdir(folder) or not os.access(folder, os.W_OK):
            _fail(f"cannot write {text!r}: {folder!r} is not a writable folder")
        if os.path.isdir(text):
            _fail(f"{text!r} is a folder, not a file")
        return text

    return parse
