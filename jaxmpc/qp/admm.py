"""The OSQP ADMM iteration in JAX (Stellato et al. 2020, "OSQP: an operator
splitting solver for quadratic programs", Algorithm 1).

Problem (the form of seed sections 7-8: cost ``1/2 X^T P X + X^T Q`` of
eqs. 80-83, equalities ``M X = N`` of eqs. 71-72 and inequalities
``L X <= K`` of eqs. 77-78 stacked as two-sided rows):

    minimise 1/2 x^T P x + q^T x   subject to   l <= A x <= u.

One iteration, on the Ruiz-scaled problem (:mod:`jaxmpc.qp.scaling`), with
``R = diag(rho)``:

    xt = x - K^{-1} (P x + q + A^T (y + R (A x - z))),  K = P + sigma I + A^T R A
    x+ = alpha xt + (1 - alpha) x
    zr = alpha A xt + (1 - alpha) z
    z+ = clip(zr + R^{-1} y, l, u)
    y+ = y + R (zr - z+)

The first line is Algorithm 1's linear system ``K xt = sigma x - q +
A^T (R z - y)`` rewritten around the current ``x``: ``K^{-1}`` is applied to
a residual that vanishes at a solution, so a fixed point is an exact KKT
point whatever the accuracy of the solve (an explicit or float32 inverse, a
factor from an older rho). ``A x`` and ``P x`` are carried, so an iteration
costs one solve, one product with ``A``, one with ``A^T`` and one with ``P``.

Rho is per row: ``rho_eq_scale * rho`` on equality rows (``l = u``),
``RHO_MIN`` on free rows (both bounds infinite), ``rho`` elsewhere.

Every ``check_every`` iterations the unscaled residuals are tested:

    ||A x - z||_inf <= eps_abs + eps_rel max(||A x||_inf, ||z||_inf)
    ||P x + q + A^T y||_inf <= eps_abs + eps_rel max(||P x||, ||A^T y||, ||q||)
    |x^T P x + q^T x + S(y)| <= eps_abs + eps_rel max(|x^T P x|, |q^T x|, |S(y)|)

(the last, the duality gap with ``S(y) = u^T y_+ + l^T y_-``, when
``check_dualgap``), as are the infeasibility certificates of the OSQP paper
(tested on the unscaled problem, as OSQP 1.x does) on ``dy``, the mean
change of ``y`` per iteration over the block of ``check_every`` iterations
since the last check (primal: ``||A^T dy|| < eps ||dy||`` and ``u^T dy_+ +
l^T dy_- < -eps ||dy||``, after projecting ``dy`` onto the polar of the
recession cone of ``[l, u]``), and on ``dx``, the mean change of ``x``
(dual: ``||P dx|| < eps ||dx||``, ``q^T dx < -eps ||dx||`` and ``A dx`` in
the recession cone, within ``eps ||dx||``). OSQP takes the change over one
iteration; its limit is the same, but in float32 its rounding noise (rows
with a large rho, such as equality rows at ``rho_eq_scale`` times rho,
magnify the rounding of ``A x`` into ``dy``) kept ``||A^T dy|| / ||dy||``
near 1e-3 on half of the primal-infeasible problems of the fuzz test
(tests/test_qp_batch.py: 518 of 1000), which then ran to ``max_iter``; over
a block the noise averages out. For the
same reason ``eps`` is at least :func:`certificate_tolerance`'s floor, the
square root of the dtype's machine epsilon (3.5e-4 in float32, 1.5e-8 in
float64).

Every ``adaptive_rho_interval`` iterations rho moves to
``rho sqrt((r_prim / scale_prim) / (r_dual / scale_dual))`` (scaled
residuals) if that changes it by more than ``adaptive_rho_tolerance``, and
``K`` is refactored.

When ``max_iter`` is reached without a termination, the last check's
iterate is tested again with ``eps_abs`` and ``eps_rel`` ten times larger
(OSQP 1.x's rule, ``INACCURATE_SCALE``); if it passes, the status is
SOLVED_INACCURATE, else MAX_ITER. With ``stall_checks`` (0: off, as OSQP)
a solve also stops as SOLVED_INACCURATE at a check that passes that looser
test when its worst ratio of residual to tolerance (primal, dual and, with
``check_dualgap``, the gap) has not fallen below ``STALL_PROGRESS`` times its
value at the last check that did, over ``stall_checks`` checks: the
iterate's rounding floor, which in float32 can lie above the tolerances of
an ill-conditioned problem (the MPC's 1e-5 force weight).

Batching. A member that has stopped is frozen (its state is not updated), so
no member's result depends on the others. Under ``vmap`` the loop has its
own batching rule (``custom_vmap``, setting ``compaction``): the batch runs
block by block until at most ``batch / compaction`` members are still
iterating; those are gathered into a buffer of that size, which runs until
at most ``batch / compaction^2`` are left, and so on down to ``MIN_TIER``
members; each buffer is scattered back when it is left. The cost of a batch
thus follows its typical member rather than its slowest. Every member runs
the same operations on the same values in whichever buffer it is, so its
iterates do not depend on the batch: the dot products of the checks and the
objective are summed in a fixed pairwise order (XLA:CPU orders a reduction
by the batch size), and buffers have ``MIN_TIER`` or more members (XLA:CPU
rounds a batch of one differently). Refactorisation runs under a
``lax.cond`` whose predicate is "any member of the buffer needs it", so a
check at which no member changes rho costs no factorisation. With
``compaction = 0`` the loop is a plain ``while_loop``, which ``vmap`` runs
until the slowest member stops; then ``axis_name`` (the batch entry point's)
gives the refactorisation its unbatched predicate.
"""

import jax
import jax.numpy as jnp
from jax import lax
from jax.custom_batching import custom_vmap

from jaxmpc.pytree import pytree_dataclass
from jaxmpc.qp import kkt, status
from jaxmpc.qp.scaling import Scaling, apply_scaling, identity_scaling, ruiz
from jaxmpc.qp.settings import RHO_MAX, RHO_MIN

__all__ = [
    "Workspace",
    "Result",
    "Aux",
    "solve_core",
    "certificate_tolerance",
    "tier_sizes",
    "RHO_TOL",
    "DIVISION_TOL",
    "INACCURATE_SCALE",
    "STALL_PROGRESS",
    "MIN_TIER",
    "TIER_AXIS",
]

RHO_TOL = 1e-4
"""Rows with ``u - l`` below this (scaled) are equality rows."""

DIVISION_TOL = 1e-30
"""Guard of the divisions in the rho estimate; a certificate candidate must
have a larger norm (OSQP's ``OSQP_DIVISION_TOL``)."""

INACCURATE_SCALE = 10.0
"""Factor on ``eps_abs`` and ``eps_rel`` of the SOLVED_INACCURATE test at
``max_iter`` (OSQP's)."""

STALL_PROGRESS = 0.5
"""Factor by which the worst residual-to-tolerance ratio must fall within
``stall_checks`` checks for a solve to count as still converging."""

MIN_TIER = 2
"""Smallest buffer of the batch-aware loop."""

TIER_AXIS = "qp_tier"
"""Name of the ``vmap`` axis of a buffer of the batch-aware loop."""


@pytree_dataclass
class Workspace:
    """What a solve leaves behind for the next solve of a problem with the
    same ``P`` and ``A`` (only ``q``, ``l``, ``u`` changed): the scaling, the
    final rho and the factor of the reduced KKT matrix at that rho.

    Attributes:
      scaling: the Ruiz :class:`~jaxmpc.qp.scaling.Scaling`.
      rho: () rho of inequality rows.
      factor: the back-end's factor for that rho.
    """

    scaling: Scaling
    rho: jnp.ndarray
    factor: object


@pytree_dataclass
class Result:
    """Outcome of a solve (unscaled).

    Attributes:
      x: (n,) primal solution (zeros when ``status`` is NON_FINITE).
      y: (m,) dual solution, ``P x + q + A^T y = 0``; ``y_i > 0`` at an
        active upper bound, ``< 0`` at an active lower bound.
      z: (m,) ``A x`` projected onto ``[l, u]``.
      status: () int32 status code (:mod:`jaxmpc.qp.status`).
      iterations: () int32 ADMM iterations run.
      prim_res: () ``||A x - z||_inf``.
      dual_res: () ``||P x + q + A^T y||_inf``.
      dual_gap: () ``x^T P x + q^T x + u^T y_+ + l^T y_-``.
      objective: () ``1/2 x^T P x + q^T x``.
      rho_updates: () int32 number of rho changes.
      polished: () bool, True when the polished point was kept.
      prim_inf_cert: (m,) unit certificate ``dy / ||dy||_inf`` when primal
        infeasible (``dy`` projected onto the polar of the recession cone of
        ``[l, u]``: ``A^T dy ~ 0``, ``u^T dy_+ + l^T dy_- < 0``), else zeros.
      dual_inf_cert: (n,) unit certificate ``dx / ||dx||_inf`` when dual
        infeasible, else zeros.
      workspace: a :class:`Workspace` for :func:`jaxmpc.qp.solve`'s
        ``workspace`` argument.
    """

    x: jnp.ndarray
    y: jnp.ndarray
    z: jnp.ndarray
    status: jnp.ndarray
    iterations: jnp.ndarray
    prim_res: jnp.ndarray
    dual_res: jnp.ndarray
    dual_gap: jnp.ndarray
    objective: jnp.ndarray
    rho_updates: jnp.ndarray
    polished: jnp.ndarray
    prim_inf_cert: jnp.ndarray
    dual_inf_cert: jnp.ndarray
    workspace: Workspace


@pytree_dataclass
class Aux:
    """What implicit differentiation needs besides the result.

    Attributes:
      lower: (m,) rows taken as active at their lower bound.
      upper: (m,) rows taken as active at their upper bound.
    """

    lower: jnp.ndarray
    upper: jnp.ndarray


@pytree_dataclass
class _State:
    x: jnp.ndarray
    z: jnp.ndarray
    y: jnp.ndarray
    Ax: jnp.ndarray
    Px: jnp.ndarray
    dx: jnp.ndarray
    dy: jnp.ndarray
    rho_bar: jnp.ndarray
    rho: jnp.ndarray
    factor: object
    status: jnp.ndarray
    iterations: jnp.ndarray
    rho_updates: jnp.ndarray
    prim_res: jnp.ndarray
    dual_res: jnp.ndarray
    dual_gap: jnp.ndarray
    near: jnp.ndarray
    anchor: jnp.ndarray
    since: jnp.ndarray


def _norm(v):
    return jnp.max(jnp.abs(v), initial=0.0)


def _sum(v):
    """Sum of a vector in a fixed pairwise order. XLA:CPU orders a reduction
    by the shapes around it, so ``jnp.sum`` of the same vector can differ in
    its last bit between batch sizes; slices and adds cannot."""
    size = 1 << (v.shape[-1] - 1).bit_length()
    v = jnp.pad(v, (0, size - v.shape[-1]))
    while v.shape[-1] > 1:
        half = v.shape[-1] // 2
        v = v[:half] + v[half:]
    return v[0]


def _dot(a, b):
    return _sum(a * b)


def _finite_or_zero(v):
    return jnp.where(jnp.isfinite(v), v, 0.0)


def _support(y, l, u):
    """``u^T y_+ + l^T y_-`` with infinite bounds contributing nothing (their
    multipliers are exactly zero, see the z and y updates)."""
    return _sum(jnp.where(y > 0, _finite_or_zero(u) * y, _finite_or_zero(l) * y))


def certificate_tolerance(eps, dtype):
    """The tolerance an infeasibility certificate is tested at: ``eps``,
    but at least the square root of ``dtype``'s machine epsilon (3.5e-4 in
    float32, 1.5e-8 in float64), the level at which rounding leaves the
    certificate residuals ``||A^T dy|| / ||dy||`` and ``||P dx|| / ||dx||``."""
    return jnp.maximum(eps, jnp.sqrt(jnp.finfo(dtype).eps).astype(dtype))


def tier_sizes(batch, ratio):
    """Buffer sizes of the batch-aware loop for a batch of ``batch`` members:
    ``batch``, then ``ceil(batch / ratio)``, ``ceil(batch / ratio^2)``, ...
    while at least ``MIN_TIER`` (only ``batch`` when ``ratio`` is 0)."""
    sizes = [batch]
    while ratio >= 2:
        nxt = -(-sizes[-1] // ratio)
        if nxt < MIN_TIER or nxt >= sizes[-1]:
            break
        sizes.append(nxt)
    return sizes


def _running(st, max_iter):
    return (st.status == status.UNSOLVED) & (st.iterations < max_iter)


def _rho_vector(rho_bar, eq, free, settings):
    rho = jnp.where(eq, settings.rho_eq_scale * rho_bar, rho_bar)
    rho = jnp.clip(rho, RHO_MIN, RHO_MAX)
    return jnp.where(free, jnp.asarray(RHO_MIN, rho.dtype), rho)


class _Solver:
    """The iteration for one (scaled) problem; methods are traced inside
    ``solve_core``."""

    def __init__(self, prob, scaling, settings, backend, axis_name, unrolled):
        self.prob = prob
        self.P, self.q, self.A, self.l, self.u = prob
        self.s = scaling
        self.settings = settings
        self.backend = backend
        self.axis_name = axis_name
        self.unrolled = unrolled
        self.eq = (self.u - self.l) < RHO_TOL
        self.free = jnp.isinf(self.l) & jnp.isinf(self.u)
        self.l_inf = jnp.isinf(self.l)
        self.u_inf = jnp.isinf(self.u)

    def factor(self, rho):
        return kkt.factor(self.backend, self.P, self.A, self.settings.sigma, rho)

    def step(self, it, rho, factor):
        x, z, y, ax, px = it
        a = self.settings.alpha
        r = px + self.q + self.A.rmatvec(y + rho * (ax - z))
        xt = x - kkt.solve(self.backend, factor, r)
        axt = self.A.matvec(xt)
        pxt = self.P.matvec(xt)
        zr = a * axt + (1 - a) * z
        z_new = jnp.clip(zr + y / rho, self.l, self.u)
        y_new = y + rho * (zr - z_new)
        return (a * xt + (1 - a) * x, z_new, y_new, a * axt + (1 - a) * ax, a * pxt + (1 - a) * px)

    def residuals(self, x, z, y, ax, px):
        """Unscaled residuals, their tolerances and the gap test."""
        st = self.settings
        s = self.s
        e_inv = 1.0 / s.E
        d_inv = 1.0 / s.D
        c_inv = 1.0 / s.c
        aty = self.A.rmatvec(y)
        prim = _norm(e_inv * (ax - z))
        prim_tol = st.eps_abs + st.eps_rel * jnp.maximum(_norm(e_inv * ax), _norm(e_inv * z))
        dual = c_inv * _norm(d_inv * (px + self.q + aty))
        dual_scale = jnp.maximum(jnp.maximum(_norm(d_inv * px), _norm(d_inv * aty)), _norm(d_inv * self.q))
        dual_tol = st.eps_abs + st.eps_rel * c_inv * dual_scale
        xpx = _dot(x, px)
        qx = _dot(self.q, x)
        sup = _support(y, self.l, self.u)
        gap = c_inv * (xpx + qx + sup)
        gap_tol = st.eps_abs + st.eps_rel * c_inv * jnp.maximum(jnp.maximum(jnp.abs(xpx), jnp.abs(qx)), jnp.abs(sup))
        return dict(prim=prim, prim_tol=prim_tol, dual=dual, dual_tol=dual_tol, gap=gap, gap_tol=gap_tol, aty=aty)

    def polar(self, dy):
        """``dy`` projected onto the polar of the recession cone of ``[l, u]``
        (zero on free rows, ``<= 0`` on rows without a lower bound, ``>= 0`` on
        rows without an upper bound)."""
        dy = jnp.where(self.free, 0.0, dy)
        dy = jnp.where(self.u_inf & ~self.l_inf, jnp.minimum(dy, 0.0), dy)
        return jnp.where(self.l_inf & ~self.u_inf, jnp.maximum(dy, 0.0), dy)

    def primal_infeasible(self, dy):
        eps = certificate_tolerance(self.settings.eps_prim_inf, dy.dtype)
        dy = self.polar(dy)
        norm = _norm(self.s.E * dy)
        lhs = _support(dy, self.l, self.u)
        atdy = _norm(self.A.rmatvec(dy) / self.s.D)
        return (norm > DIVISION_TOL) & (lhs < -eps * norm) & (atdy < eps * norm)

    def dual_infeasible(self, dx, pdx, adx):
        eps = certificate_tolerance(self.settings.eps_dual_inf, dx.dtype)
        s = self.s
        norm = _norm(s.D * dx)
        cost = _dot(self.q, dx) < -s.c * eps * norm
        flat = _norm(pdx / s.D) < s.c * eps * norm
        adx = adx / s.E
        cone = jnp.all((self.u_inf | (adx <= eps * norm)) & (self.l_inf | (adx >= -eps * norm)))
        return (norm > DIVISION_TOL) & cost & flat & cone

    def rho_estimate(self, x, z, y, ax, px, aty, rho_bar):
        prim = _norm(ax - z) / (jnp.maximum(_norm(ax), _norm(z)) + DIVISION_TOL)
        dual = _norm(px + self.q + aty) / (
            jnp.maximum(jnp.maximum(_norm(px), _norm(aty)), _norm(self.q)) + DIVISION_TOL
        )
        return jnp.clip(rho_bar * jnp.sqrt(prim / (dual + DIVISION_TOL)), RHO_MIN, RHO_MAX)

    def running(self, st: _State):
        """Whether ``st`` is still iterating."""
        return _running(st, self.settings.max_iter)

    def block(self, st: _State) -> _State:
        """``check_every`` iterations, then the checks; frozen once stopped."""
        cfg = self.settings
        k = cfg.check_every
        it0 = (st.x, st.z, st.y, st.Ax, st.Px)
        x, z, y, ax, px = lax.fori_loop(0, k, lambda _, it: self.step(it, st.rho, st.factor), it0)
        iterations = st.iterations + k
        res = self.residuals(x, z, y, ax, px)
        prim_ok = res["prim"] <= res["prim_tol"]
        dual_ok = res["dual"] <= res["dual_tol"]
        gap_ok = jnp.abs(res["gap"]) <= res["gap_tol"] if cfg.check_dualgap else True
        loose = INACCURATE_SCALE
        near = (res["prim"] <= loose * res["prim_tol"]) & (res["dual"] <= loose * res["dual_tol"])
        if cfg.check_dualgap:
            near = near & (jnp.abs(res["gap"]) <= loose * res["gap_tol"])
        anchor, since, stalled = st.anchor, st.since, False
        if cfg.stall_checks:
            ratio = jnp.maximum(res["prim"] / res["prim_tol"], res["dual"] / res["dual_tol"])
            if cfg.check_dualgap:
                ratio = jnp.maximum(ratio, jnp.abs(res["gap"]) / res["gap_tol"])
            progress = ratio < STALL_PROGRESS * st.anchor
            anchor = jnp.where(progress, ratio, st.anchor)
            since = jnp.where(progress, 0, st.since + 1).astype(jnp.int32)
            stalled = near & (since >= cfg.stall_checks)
        dx, dy = (x - st.x) / k, (y - st.y) / k
        pinf = ~prim_ok & self.primal_infeasible(dy)
        dinf = ~dual_ok & self.dual_infeasible(dx, (px - st.Px) / k, (ax - st.Ax) / k)
        finite = jnp.all(jnp.isfinite(x)) & jnp.all(jnp.isfinite(y)) & jnp.all(jnp.isfinite(z))
        new_status = jnp.where(
            ~finite,
            status.NON_FINITE,
            jnp.where(
                prim_ok & dual_ok & gap_ok,
                status.SOLVED,
                jnp.where(
                    pinf,
                    status.PRIMAL_INFEASIBLE,
                    jnp.where(dinf, status.DUAL_INFEASIBLE,
                              jnp.where(stalled, status.SOLVED_INACCURATE, status.UNSOLVED)),
                ),
            ),
        ).astype(jnp.int32)
        new = st.replace(
            x=x,
            z=z,
            y=y,
            Ax=ax,
            Px=px,
            dx=dx,
            dy=dy,
            status=new_status,
            iterations=iterations,
            prim_res=res["prim"],
            dual_res=res["dual"],
            dual_gap=res["gap"],
            near=near,
            anchor=anchor,
            since=since,
        )
        if cfg.adaptive_rho:
            new = self.adapt(new, res["aty"], iterations)
        active = st.status == status.UNSOLVED
        return jax.tree_util.tree_map(lambda a, b: jnp.where(active, a, b), new, st)

    def adapt(self, st, aty, iterations):
        cfg = self.settings
        rho_new = self.rho_estimate(st.x, st.z, st.y, st.Ax, st.Px, aty, st.rho_bar)
        due = (iterations % cfg.adaptive_rho_interval) == 0
        tol = cfg.adaptive_rho_tolerance
        need = due & (st.status == status.UNSOLVED) & ((rho_new > st.rho_bar * tol) | (rho_new < st.rho_bar / tol))
        if self.axis_name is not None:
            pred = lax.psum(need.astype(jnp.int32), self.axis_name) > 0
        else:
            pred = need

        def refactor(_):
            rho_vec = _rho_vector(rho_new, self.eq, self.free, cfg)
            fac = self.factor(rho_vec)
            pick = lambda a, b: jnp.where(need, a, b)
            return (
                pick(rho_new, st.rho_bar),
                pick(rho_vec, st.rho),
                jax.tree_util.tree_map(pick, fac, st.factor),
            )

        def keep(_):
            return st.rho_bar, st.rho, st.factor

        rho_bar, rho, fac = lax.cond(pred, refactor, keep, None)
        return st.replace(rho_bar=rho_bar, rho=rho, factor=fac, rho_updates=st.rho_updates + need.astype(jnp.int32))

    def run(self, st):
        cfg = self.settings
        n_blocks = cfg.max_iter // cfg.check_every
        if self.unrolled:
            return lax.scan(lambda s, _: (self.block(s), None), st, None, length=n_blocks)[0]
        if cfg.compaction == 0:
            return lax.while_loop(self.running, self.block, st)
        return _batch_aware_loop(self.backend)(cfg, self.prob, self.s, st)

    def active_sets(self, z, y):
        """Rows guessed active at the solution (OSQP's polishing rule; an
        equality row is always active, at the bound its multiplier's sign
        names)."""
        lower = ((z - self.l < -y) & ~self.l_inf) | (self.eq & (y <= 0))
        upper = (((self.u - z < y) & ~self.u_inf) | (self.eq & (y > 0))) & ~lower
        return lower, upper

    def polish(self, st, lower, upper):
        """The KKT point of the guessed active set, and whether to keep it."""
        cfg = self.settings
        active = lower | upper
        bound = jnp.where(lower, self.l, jnp.where(upper, self.u, 0.0))
        fac = kkt.active_factor(self.backend, self.P, self.A, active, cfg.delta)
        x, y = kkt.active_solve(
            self.backend, fac, self.P, self.A, active, cfg.delta, -self.q, bound, cfg.polish_refine_iter
        )
        ax = self.A.matvec(x)
        z = jnp.clip(ax, self.l, self.u)
        res = self.residuals(x, z, y, ax, self.P.matvec(x))
        y_u = self.s.E * y / self.s.c
        signs = jnp.all(self.eq | ~lower | (y_u <= cfg.eps_abs)) & jnp.all(self.eq | ~upper | (y_u >= -cfg.eps_abs))
        better = (
            ((res["prim"] < st.prim_res) & (res["dual"] < st.dual_res))
            | ((res["prim"] < st.prim_res) & (st.dual_res < 1e-10))
            | ((res["dual"] < st.dual_res) & (st.prim_res < 1e-10))
        )
        keep = signs & better & jnp.all(jnp.isfinite(x)) & jnp.all(jnp.isfinite(y))
        return (x, z, y, res), keep


def _compacted(data, batched, st, backend):
    """The iteration loop over a batch with compaction into smaller buffers
    (module docstring, "Batching").

    Args:
      data: ``(settings, prob, scaling)``; leaves flagged in ``batched`` carry
        the batch axis first, the others are shared.
      batched: booleans with the structure of ``data``.
      st: the batched :class:`_State`.
    """
    settings = data[0]
    size = st.status.shape[0]
    sizes = tier_sizes(size, settings.compaction)
    stops = sizes[1:] + [0]
    axes = jax.tree_util.tree_map(lambda b: 0 if b else None, batched)

    def blocks(d, s):
        def one(d1, x):
            cfg, p, sc = d1
            return _Solver(p, sc, cfg, backend, TIER_AXIS, False).block(x)

        return jax.vmap(one, in_axes=(axes, 0), axis_name=TIER_AXIS)(d, s)

    running = lambda s: _running(s, settings.max_iter)

    def run_tier(d, s, stop):
        return lax.while_loop(lambda x: jnp.sum(running(x)) > stop, lambda x: blocks(d, x), s)

    st = run_tier(data, st, stops[0])
    for tier, stop in zip(sizes[1:], stops[1:]):
        # Filler slots (index ``size``) copy the last member and are frozen; the scatter drops them.
        idx = jnp.nonzero(running(st), size=tier, fill_value=size)[0]
        take = lambda v: jnp.take(v, idx, axis=0, mode="clip")
        sub = jax.tree_util.tree_map(take, st)
        sub = sub.replace(status=jnp.where(idx < size, sub.status, status.MAX_ITER).astype(jnp.int32))
        sub_data = jax.tree_util.tree_map(lambda v, b: take(v) if b else v, data, batched)
        sub = run_tier(sub_data, sub, stop)
        st = jax.tree_util.tree_map(lambda v, w: v.at[idx].set(w, mode="drop"), st, sub)
    return st


def _batch_aware_loop(backend):
    """The iteration loop ``(settings, prob, scaling, state) -> state``: a
    ``while_loop`` for one problem, :func:`_compacted` under ``vmap``."""

    def single(settings, prob, scaling, st):
        solver = _Solver(prob, scaling, settings, backend, None, False)
        return lax.while_loop(solver.running, solver.block, st)

    loop = custom_vmap(single)

    @loop.def_vmap
    def rule(axis_size, in_batched, settings, prob, scaling, st):
        st = jax.tree_util.tree_map(
            lambda v, b: v if b else jnp.broadcast_to(v, (axis_size,) + jnp.shape(v)), st, in_batched[3]
        )
        out = _compacted((settings, prob, scaling), tuple(in_batched[:3]), st, backend)
        return out, jax.tree_util.tree_map(lambda _: True, out)

    return loop


def solve_core(P, q, A, l, u, settings, backend, x0, y0, bad, workspace=None, axis_name=None):
    """Solve one QP (operators ``P``, ``A`` and arrays ``q``, ``l``, ``u``,
    already checked and cast).

    Args:
      settings: :class:`~jaxmpc.qp.settings.Settings` with leaves cast to the
        problem's dtype.
      backend: a concrete back-end name (:func:`jaxmpc.qp.kkt.resolve_backend`).
      x0, y0: warm start (unscaled), or None for zeros.
      bad: () status to return without iterating (NON_FINITE for non-finite
        data, PRIMAL_INFEASIBLE for ``l > u``) or UNSOLVED.
      workspace: a :class:`Workspace` of an earlier solve with the same ``P``
        and ``A``, or None.
      axis_name: name of the ``vmap`` axis this call is batched over, if any
        (used by the plain loop of ``compaction = 0`` only).

    Returns:
      ``(Result, Aux)``.
    """
    n = q.shape[0]
    m = l.shape[0]
    dtype = q.dtype
    unrolled = settings.diff == "unrolled"
    if workspace is not None:
        scaling = jax.tree_util.tree_map(lax.stop_gradient, workspace.scaling)
    elif settings.scaling:
        scaling = ruiz(P, q, A, settings.scaling)
    else:
        scaling = identity_scaling(n, m, dtype)
    prob = apply_scaling(scaling, P, q, A, l, u)
    solver = _Solver(prob, scaling, settings, backend, axis_name, unrolled)
    if workspace is not None:
        rho_bar = lax.stop_gradient(workspace.rho)
        rho = _rho_vector(rho_bar, solver.eq, solver.free, settings)
        fac = jax.tree_util.tree_map(lax.stop_gradient, workspace.factor)
    else:
        rho_bar = jnp.clip(settings.rho, RHO_MIN, RHO_MAX).astype(dtype)
        rho = _rho_vector(rho_bar, solver.eq, solver.free, settings)
        fac = solver.factor(rho)
    xs = jnp.zeros(n, dtype) if x0 is None else x0 / scaling.D
    ys = jnp.zeros(m, dtype) if y0 is None else y0 * scaling.c / scaling.E
    ax = solver.A.matvec(xs)
    zs = jnp.clip(ax, solver.l, solver.u)
    start = jnp.where(fac.indefinite, status.NON_CONVEX, bad).astype(jnp.int32)
    zero = jnp.zeros((), dtype)
    st = _State(
        x=xs,
        z=zs,
        y=ys,
        Ax=ax,
        Px=solver.P.matvec(xs),
        dx=jnp.zeros(n, dtype),
        dy=jnp.zeros(m, dtype),
        rho_bar=rho_bar,
        rho=rho,
        factor=fac,
        status=start,
        iterations=jnp.zeros((), jnp.int32),
        rho_updates=jnp.zeros((), jnp.int32),
        prim_res=zero,
        dual_res=zero,
        dual_gap=zero,
        near=jnp.zeros((), bool),
        anchor=jnp.asarray(jnp.inf, dtype),
        since=jnp.zeros((), jnp.int32),
    )
    st = solver.run(st)
    stopped = jnp.where(st.near, status.SOLVED_INACCURATE, status.MAX_ITER)
    code = jnp.where(st.status == status.UNSOLVED, stopped, st.status).astype(jnp.int32)
    lower, upper = solver.active_sets(st.z, st.y)
    x, z, y = st.x, st.z, st.y
    prim, dual, gap = st.prim_res, st.dual_res, st.dual_gap
    polished = jnp.zeros((), bool)
    if settings.polish:
        (xp, zp, yp, res), keep = solver.polish(st, lower, upper)
        polished = keep & (code == status.SOLVED)
        pick = lambda a, b: jnp.where(polished, a, b)
        x, z, y = pick(xp, x), pick(zp, z), pick(yp, y)
        prim, dual, gap = pick(res["prim"], prim), pick(res["dual"], dual), pick(res["gap"], gap)
        lower, upper = solver.active_sets(z, y)
    ok = (code != status.NON_FINITE) & (code != status.NON_CONVEX)
    x_u = jnp.where(ok, scaling.D * x, 0.0)
    y_u = jnp.where(ok, scaling.E * y / scaling.c, 0.0)
    z_u = jnp.where(ok, z / scaling.E, 0.0)
    dy_u = scaling.E * solver.polar(st.dy)
    dx_u = scaling.D * st.dx
    pcert = jnp.where(code == status.PRIMAL_INFEASIBLE, dy_u / jnp.maximum(_norm(dy_u), DIVISION_TOL), 0.0)
    dcert = jnp.where(code == status.DUAL_INFEASIBLE, dx_u / jnp.maximum(_norm(dx_u), DIVISION_TOL), 0.0)
    px_u = P.matvec(x_u)
    result = Result(
        x=x_u,
        y=y_u,
        z=z_u,
        status=code,
        iterations=st.iterations,
        prim_res=jnp.where(ok, prim, 0.0),
        dual_res=jnp.where(ok, dual, 0.0),
        dual_gap=jnp.where(ok, gap, 0.0),
        objective=0.5 * _dot(x_u, px_u) + _dot(jnp.where(ok, q, 0.0), x_u),
        rho_updates=st.rho_updates,
        polished=polished,
        prim_inf_cert=pcert,
        dual_inf_cert=dcert,
        workspace=Workspace(scaling=scaling, rho=st.rho_bar, factor=st.factor),
    )
    return result, Aux(lower=lower & ok, upper=upper & ok)
