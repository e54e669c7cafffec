"""Ruiz equilibration of the QP (the OSQP paper's preconditioning).

The scaled problem is ``Pb = c D P D``, ``qb = c D q``, ``Ab = E A D``,
``lb = E l``, ``ub = E u`` with positive diagonal ``D`` (n), ``E`` (m) and a
cost scale ``c``. Each pass divides every column of the KKT matrix
``[[P, A^T], [A, 0]]`` by the square root of its infinity norm (columns of
``P`` and ``A`` give ``D``, rows of ``A`` give ``E``), then rescales the cost
so that the mean column norm of ``Pb`` or ``||qb||_inf`` is one. The
iterates map back as ``x = D xb``, ``y = E yb / c``, ``z = zb / E``.

Norms below ``MIN_SCALING`` (empty rows or columns) leave their entry
unscaled; factors are clipped to ``[1 / MAX_SCALING, 1 / MIN_SCALING]``
(OSQP's limits).
"""

import jax.numpy as jnp
from jax import lax

from jaxmpc.pytree import pytree_dataclass

__all__ = ["Scaling", "MIN_SCALING", "MAX_SCALING", "ruiz", "identity_scaling", "apply_scaling"]

MIN_SCALING = 1e-4
MAX_SCALING = 1e4


@pytree_dataclass
class Scaling:
    """Diagonal scaling of a QP.

    Attributes:
      D: (n,) variable scaling.
      E: (m,) constraint scaling.
      c: () cost scaling.
    """

    D: jnp.ndarray
    E: jnp.ndarray
    c: jnp.ndarray


def _limit(v):
    return jnp.where(v < MIN_SCALING, 1.0, jnp.minimum(v, MAX_SCALING))


def identity_scaling(n, m, dtype):
    """No scaling: ``D = 1``, ``E = 1``, ``c = 1``."""
    return Scaling(D=jnp.ones(n, dtype), E=jnp.ones(m, dtype), c=jnp.ones((), dtype))


def apply_scaling(s: Scaling, P, q, A, l, u):
    """The scaled problem ``(c D P D, c D q, E A D, E l, E u)``."""
    return (
        P.scale(s.c * s.D, s.D),
        s.c * s.D * q,
        A.scale(s.E, s.D),
        s.E * l,
        s.E * u,
    )


def ruiz(P, q, A, passes):
    """Ruiz equilibration of ``(P, q, A)`` with at most ``passes`` passes.

    A pass whose factors are all exactly one leaves the problem as it was, so
    every later pass would repeat it: the loop stops there, with the factors
    ``passes`` passes give, bit for bit. That is the rule rather than the
    exception for problems whose column norms fall below :data:`MIN_SCALING`
    (left unscaled): the condensed MPC's at the seed's ``w_f = 1e-5`` stops
    after its second pass, which only checks the first's cost scale.

    The factors are computed without gradient (the solution does not depend
    on them), so differentiating through the scaled problem differentiates
    the data only.

    Returns:
      A :class:`Scaling`.
    """
    n = q.shape[0]
    m = A.shape[0]
    P, q, A = (lax.stop_gradient(v) for v in (P, q, A))

    def one_pass(carry):
        k, Ps, qs, As, s, _ = carry
        col = jnp.maximum(Ps.abs_col_max(), As.abs_col_max())
        d = 1.0 / jnp.sqrt(_limit(col))
        e = 1.0 / jnp.sqrt(_limit(As.abs_row_max()))
        Ps = Ps.scale(d, d)
        As = As.scale(e, d)
        qs = d * qs
        cost = jnp.maximum(jnp.mean(Ps.abs_col_max()), jnp.max(jnp.abs(qs)))
        gamma = 1.0 / _limit(cost)
        Ps = Ps.scale(gamma * jnp.ones_like(d), jnp.ones_like(d))
        changed = jnp.any(d != 1) | jnp.any(e != 1) | (gamma != 1)
        return k + 1, Ps, gamma * qs, As, Scaling(D=s.D * d, E=s.E * e, c=s.c * gamma), changed

    init = (jnp.zeros((), jnp.int32), P, q, A, identity_scaling(n, m, q.dtype), jnp.ones((), bool))
    return lax.while_loop(lambda c: (c[0] < passes) & c[5], one_pass, init)[4]
