"""Solver settings, a pytree: tolerances and step parameters are leaves,
sizes, flags and back-end choices are static.

The default values are OSQP 1.x's own (its C library defaults, which
``osqp.OSQP().settings`` prints for osqp 1.1.3), so "the same settings"
means the same numbers in both solvers. The MPC's choices (e.g. tighter
tolerances, the seed's alpha 1.6, sigma 1e-6) are set by its caller.
"""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from jaxmpc.pytree import pytree_dataclass, static_field

__all__ = ["Settings", "make_settings", "KKT_BACKENDS", "DIFF_MODES", "RHO_MIN", "RHO_MAX"]

KKT_BACKENDS = ("auto", "cholesky", "inverse", "banded")
"""Linear-system back-ends (see :mod:`jaxmpc.qp.kkt`)."""

DIFF_MODES = ("implicit", "unrolled")
"""How gradients are taken (see :mod:`jaxmpc.qp.diff`)."""

RHO_MIN = 1e-6
"""Smallest step size rho; also the rho of rows with both bounds infinite."""

RHO_MAX = 1e6
"""Largest step size rho."""


@pytree_dataclass
class Settings:
    """Settings of :func:`jaxmpc.qp.solve`.

    Leaves (may be traced, batched or differentiated through in unrolled mode):

    Attributes:
      eps_abs: absolute tolerance on the unscaled residuals.
      eps_rel: relative tolerance on the unscaled residuals.
      eps_prim_inf: tolerance of the primal-infeasibility certificate
        (raised to the square root of the machine epsilon, 3.5e-4 in
        float32, below which rounding leaves the certificate:
        :func:`jaxmpc.qp.admm.certificate_tolerance`).
      eps_dual_inf: tolerance of the dual-infeasibility certificate (the
        same floor).
      rho: initial ADMM step size of inequality rows.
      sigma: proximal weight on x (keeps the reduced KKT matrix definite).
      alpha: over-relaxation, in (0, 2).
      rho_eq_scale: rho of equality rows (l = u) over rho of inequality rows.
      adaptive_rho_tolerance: rho is changed (and the KKT matrix refactored)
        only when the estimate moves by more than this factor.
      delta: regularisation of the active-set KKT solves (polishing and
        implicit differentiation), removed by iterative refinement.

    Static (changing them recompiles):

    Attributes:
      max_iter: iteration budget, a multiple of ``check_every``.
      check_every: iterations between termination checks.
      stall_checks: stop with SOLVED_INACCURATE once the iterate passes the
        SOLVED_INACCURATE test (tolerances ``INACCURATE_SCALE`` times larger)
        and its worst residual-to-tolerance ratio has not halved over this
        many checks: the iterate has reached the floor the dtype's rounding
        leaves. 0 (the default, as OSQP): never; the solve runs to a
        solution or ``max_iter``. In float32 the MPC's QPs with the seed's
        1e-5 tolerances stop improving after some 500 iterations on the
        hardest 1 % of them yet run to 4000, which the same problems in
        float64 solve in 200 (experiments/RESULTS.md, 2026-12-22).
      scaling: Ruiz equilibration passes (0: none).
      adaptive_rho: adapt rho from the residual ratio.
      adaptive_rho_interval: iterations between rho updates, a multiple of
        ``check_every``.
      check_dualgap: also require a small duality gap to declare a solution
        (as OSQP 1.x does).
      polish: after convergence, solve the KKT system of the guessed active
        set and keep the result when its residuals are smaller.
      polish_refine_iter: iterative-refinement steps of the polishing solve.
      diff_refine_iter: iterative-refinement steps of the implicit-
        differentiation solve.
      compaction: the batch-aware loop under ``vmap``: once at most
        ``batch / compaction`` members are still iterating, they continue in
        a buffer of that size (then ``batch / compaction^2``, ...), so the
        cost follows the batch's typical member, not its slowest; results do
        not change. 0: a plain ``while_loop``, in which ``vmap`` runs every
        member until the slowest stops. 0 or an integer >= 2. The default 4
        gives the small batches of CPU runs buffers too (8 -> 2, 16 -> 4,
        32 -> 8 -> 2; at 16 no batch below 32 has one): on the push-recovery
        task's closed loop in float32, where a few MPC solves a step run to
        ``max_iter``, 16 robots x 3 s ran 2.9x faster than at 16 and 32 x 1 s
        1.6x, for 3-10 s more compilation (2: 3.9x and 2.3x, for 18-38 s
        more; experiments/RESULTS.md, fourteenth session).
      kkt: linear-system back-end: ``'cholesky'`` (dense factor, two
        triangular solves an iteration), ``'inverse'`` (explicit inverse, one
        matrix-vector product an iteration), ``'banded'`` (block-tridiagonal
        factor for staged problems) or ``'auto'`` (``'banded'`` when the
        operators allow it, else ``'inverse'``).
      diff: ``'implicit'`` (custom JVP through the KKT conditions of the
        returned point) or ``'unrolled'`` (autodiff through a fixed
        ``max_iter`` iterations).
    """

    eps_abs: jnp.ndarray = 1e-3
    eps_rel: jnp.ndarray = 1e-3
    eps_prim_inf: jnp.ndarray = 1e-4
    eps_dual_inf: jnp.ndarray = 1e-4
    rho: jnp.ndarray = 0.1
    sigma: jnp.ndarray = 1e-6
    alpha: jnp.ndarray = 1.6
    rho_eq_scale: jnp.ndarray = 1e3
    adaptive_rho_tolerance: jnp.ndarray = 5.0
    delta: jnp.ndarray = 1e-6
    max_iter: int = static_field(4000)
    check_every: int = static_field(25)
    stall_checks: int = static_field(0)
    scaling: int = static_field(10)
    adaptive_rho: bool = static_field(True)
    adaptive_rho_interval: int = static_field(50)
    check_dualgap: bool = static_field(True)
    polish: bool = static_field(False)
    polish_refine_iter: int = static_field(3)
    diff_refine_iter: int = static_field(5)
    compaction: int = static_field(4)
    kkt: str = static_field("auto")
    diff: str = static_field("implicit")

    def astype(self, dtype):
        """The same settings with every leaf an array of ``dtype``."""
        return jax.tree_util.tree_map(lambda v: jnp.asarray(v, dtype), self)


_LEAF_RULES = {
    "eps_abs": (0.0, math.inf, True, "a number >= 0"),
    "eps_rel": (0.0, math.inf, True, "a number >= 0"),
    "eps_prim_inf": (0.0, math.inf, True, "a number >= 0"),
    "eps_dual_inf": (0.0, math.inf, True, "a number >= 0"),
    "rho": (0.0, math.inf, False, "a number > 0"),
    "sigma": (0.0, math.inf, False, "a number > 0"),
    "alpha": (0.0, 2.0, False, "a number in (0, 2)"),
    "rho_eq_scale": (0.0, math.inf, False, "a number > 0"),
    "adaptive_rho_tolerance": (1.0, math.inf, True, "a number >= 1"),
    "delta": (0.0, math.inf, False, "a number > 0"),
}


def _check_leaf(name, value):
    lo, hi, closed, allowed = _LEAF_RULES[name]
    if isinstance(value, jax.core.Tracer):
        return
    v = np.asarray(value)
    if v.ndim:
        return
    v = float(v)
    ok = math.isfinite(v) and (lo <= v if closed else lo < v) and v < hi
    if not ok:
        raise ValueError(f"setting {name}={value!r} is not allowed: it must be {allowed}")


def _check_static(s):
    def positive_int(name):
        v = getattr(s, name)
        if not isinstance(v, int) or isinstance(v, bool) or v < 1:
            raise ValueError(f"setting {name}={v!r} is not allowed: it must be an integer >= 1")

    positive_int("max_iter")
    positive_int("check_every")
    positive_int("adaptive_rho_interval")
    for name in ("scaling", "polish_refine_iter", "diff_refine_iter", "stall_checks"):
        v = getattr(s, name)
        if not isinstance(v, int) or isinstance(v, bool) or v < 0:
            raise ValueError(f"setting {name}={v!r} is not allowed: it must be an integer >= 0")
    c = s.compaction
    if not isinstance(c, int) or isinstance(c, bool) or c < 0 or c == 1:
        raise ValueError(f"setting compaction={c!r} is not allowed: it must be 0 (off) or an integer >= 2")
    if s.max_iter % s.check_every:
        raise ValueError(
            f"setting max_iter={s.max_iter} is not allowed: it must be a multiple of check_every={s.check_every}"
        )
    if s.adaptive_rho and s.adaptive_rho_interval % s.check_every:
        raise ValueError(
            f"setting adaptive_rho_interval={s.adaptive_rho_interval} is not allowed: it must be a multiple of "
            f"check_every={s.check_every}"
        )
    if s.kkt not in KKT_BACKENDS:
        raise ValueError(f"setting kkt={s.kkt!r} is not allowed: choose one of {', '.join(KKT_BACKENDS)}")
    if s.diff not in DIFF_MODES:
        raise ValueError(f"setting diff={s.diff!r} is not allowed: choose one of {', '.join(DIFF_MODES)}")
    for name in ("adaptive_rho", "check_dualgap", "polish"):
        if not isinstance(getattr(s, name), bool):
            raise ValueError(f"setting {name}={getattr(s, name)!r} is not allowed: it must be True or False")


def make_settings(settings=None, **overrides) -> Settings:
    """Checked :class:`Settings`: ``settings`` (or the defaults) with
    ``overrides`` applied.

    Raises:
      ValueError: an unknown name or a value outside its allowed range.
    """
    base = Settings() if settings is None else settings
    if not isinstance(base, Settings):
        raise ValueError(f"settings must be a jaxmpc.qp.Settings, got {type(base).__name__}")
    names = {f.name for f in dataclasses.fields(Settings)}
    unknown = sorted(set(overrides) - names)
    if unknown:
        raise ValueError(f"unknown setting(s) {', '.join(unknown)}; allowed: {', '.join(sorted(names))}")
    s = base.replace(**overrides) if overrides else base
    for name in _LEAF_RULES:
        _check_leaf(name, getattr(s, name))
    _check_static(s)
    return s
