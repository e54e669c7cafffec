"""jaxmpc.qp building blocks against NumPy: the pure-JAX Cholesky, the
structured operators, the KKT back-ends, Ruiz scaling, and structured
solves against dense ones and OSQP."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmpc import qp
from jaxmpc.qp import kkt, linalg, problems, scaling
from jaxmpc.qp.operators import BlockBidiagonal, BlockDiagonal, Dense, as_operator


def _spd(rng, n, shift=0.1):
    g = rng.standard_normal((n, n))
    return g @ g.T + shift * np.eye(n)


@pytest.mark.parametrize("n,block", [(5, 32), (45, 16), (64, 32)])
def test_cholesky_and_solves_match_numpy(n, block):
    rng = np.random.default_rng(n)
    K = _spd(rng, n)
    f = linalg.cholesky(jnp.asarray(K), block=block)
    L = np.asarray(f.lower)[:n, :n]
    ref = np.linalg.cholesky(K)
    np.testing.assert_allclose(L, ref, rtol=1e-10, atol=1e-12)
    b = rng.standard_normal((n, 3))
    np.testing.assert_allclose(linalg.solve_lower(f, b), np.linalg.solve(ref, b), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(linalg.solve_upper(f, b), np.linalg.solve(ref.T, b), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(linalg.cho_solve(f, b[:, 0]), np.linalg.solve(K, b[:, 0]), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(linalg.cho_inverse(f), np.linalg.inv(K), rtol=1e-9, atol=1e-12)
    assert not bool(f.indefinite)


def test_cholesky_under_vmap_and_indefinite_flag():
    rng = np.random.default_rng(0)
    Ks = np.stack([_spd(rng, 6) for _ in range(4)])
    Ks[2] = Ks[2] - 100 * np.eye(6)
    fs = jax.vmap(linalg.cholesky)(jnp.asarray(Ks))
    assert list(np.asarray(fs.indefinite)) == [False, False, True, False]
    assert np.all(np.isfinite(fs.lower))
    np.testing.assert_allclose(np.asarray(fs.lower[0]), np.linalg.cholesky(Ks[0]), rtol=1e-10)
    psd = np.ones((3, 3))
    f = linalg.cholesky(jnp.asarray(psd))
    assert np.all(np.isfinite(f.lower)) and not bool(f.indefinite)


def test_small_routines():
    rng = np.random.default_rng(1)
    K = _spd(rng, 7)
    L, piv = linalg.chol_small(jnp.asarray(K))
    np.testing.assert_allclose(L, np.linalg.cholesky(K), rtol=1e-10)
    np.testing.assert_allclose(linalg.tri_inv_small(L), np.linalg.inv(np.linalg.cholesky(K)), rtol=1e-9, atol=1e-12)
    assert float(piv) > 0



def test_small_routines_on_an_active_set():
    """A matrix that is the identity outside some rows and columns: the loops over the active
    ones alone give NumPy's factor and inverse (batched over different sets, as in a vmap)."""
    rng = np.random.default_rng(2)
    n = 9
    masks = np.array([rng.random(n) < 0.5 for _ in range(3)] + [np.zeros(n, bool), np.ones(n, bool)])
    Ks = []
    for mask in masks:
        K = np.eye(n)
        idx = np.nonzero(mask)[0]
        K[np.ix_(idx, idx)] = _spd(rng, idx.size) if idx.size else K[np.ix_(idx, idx)]
        Ks.append(K)
    L, piv = jax.vmap(lambda k, m: linalg.chol_small(k, active=m))(jnp.asarray(np.stack(Ks)), jnp.asarray(masks))
    inv = jax.vmap(lambda l, m: linalg.tri_inv_small(l, active=m))(L, jnp.asarray(masks))
    for K, Lk, Ik in zip(Ks, np.asarray(L), np.asarray(inv)):
        np.testing.assert_allclose(Lk, np.linalg.cholesky(K), rtol=1e-10, atol=1e-14)
        np.testing.assert_allclose(Ik, np.linalg.inv(np.linalg.cholesky(K)), rtol=1e-9, atol=1e-12)


def _operators(rng):
    n_st, r, s = 4, 5, 3
    bid = BlockBidiagonal(diag=jnp.asarray(rng.standard_normal((n_st, r, s))), sub=jnp.asarray(rng.standard_normal((n_st, r, s))))
    bd = BlockDiagonal(jnp.asarray(rng.standard_normal((6, 3, 2))))
    dense = Dense(jnp.asarray(rng.standard_normal((7, 4))))
    return [bid, bd, dense]


def test_operators_match_their_dense_matrix():
    rng = np.random.default_rng(2)
    for op in _operators(rng):
        M = np.asarray(op.to_dense())
        rows, cols = M.shape
        assert op.shape == (rows, cols)
        x, y = rng.standard_normal(cols), rng.standard_normal(rows)
        w, c = rng.random(rows), rng.random(cols)
        np.testing.assert_allclose(op.matvec(x), M @ x, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(op.rmatvec(y), M.T @ y, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(op.abs_row_max(), np.abs(M).max(axis=1))
        np.testing.assert_allclose(op.abs_col_max(), np.abs(M).max(axis=0))
        np.testing.assert_allclose(op.scale(jnp.asarray(w), jnp.asarray(c)).to_dense(), w[:, None] * M * c, rtol=1e-12)
        np.testing.assert_allclose(op.gram(jnp.asarray(w)), M.T @ np.diag(w) @ M, rtol=1e-10, atol=1e-12)
        assert op.bytes_per_product() > 0


def test_gram_stages_and_from_dense():
    rng = np.random.default_rng(3)
    bid, bd, _ = _operators(rng)
    for op, stages in ((bid, 4), (bd, 3)):
        w = rng.random(op.shape[0])
        diag, sub = op.gram_stages(jnp.asarray(w), stages)
        G = np.asarray(op.to_dense()).T @ np.diag(w) @ np.asarray(op.to_dense())
        s = G.shape[0] // stages
        for k in range(stages):
            np.testing.assert_allclose(diag[k], G[k * s:(k + 1) * s, k * s:(k + 1) * s], rtol=1e-10, atol=1e-12)
            if k:
                np.testing.assert_allclose(sub[k], G[k * s:(k + 1) * s, (k - 1) * s:k * s], rtol=1e-10, atol=1e-12)
    again = BlockBidiagonal.from_dense(bid.to_dense(), 4)
    np.testing.assert_array_equal(again.to_dense(), bid.to_dense())
    np.testing.assert_array_equal(BlockDiagonal.from_dense(bd.to_dense(), 6).blocks, bd.blocks)
    with pytest.raises(ValueError, match="stages"):
        BlockBidiagonal.from_dense(jnp.zeros((5, 6)), 4)
    assert isinstance(as_operator(np.eye(2)), Dense)
    with pytest.raises(ValueError, match="2-D"):
        as_operator(np.zeros(3))


@pytest.mark.parametrize("backend", ["cholesky", "inverse", "banded"])
def test_kkt_backends_solve_the_reduced_system(backend):
    rng = np.random.default_rng(4)
    n_st, r, s = 5, 6, 4
    A = BlockBidiagonal(diag=jnp.asarray(rng.standard_normal((n_st, r, s))), sub=jnp.asarray(rng.standard_normal((n_st, r, s))))
    blocks = rng.standard_normal((n_st * 2, 2, 2))
    P = BlockDiagonal(jnp.asarray(blocks @ np.swapaxes(blocks, 1, 2)))
    assert kkt.stages_of(P, A) == n_st
    assert kkt.resolve_backend("auto", P, A) == "banded"
    rho = rng.random(A.shape[0])
    K = np.asarray(P.to_dense()) + 1e-3 * np.eye(P.shape[0]) + np.asarray(A.gram(jnp.asarray(rho)))
    f = kkt.factor(backend, P, A, 1e-3, jnp.asarray(rho))
    b = rng.standard_normal(P.shape[0])
    np.testing.assert_allclose(kkt.solve(backend, f, jnp.asarray(b)), np.linalg.solve(K, b), rtol=1e-8, atol=1e-10)
    assert not bool(f.indefinite)
    assert kkt.bytes_per_solve(backend, f) > 0


def test_active_set_solve_is_exact_after_refinement():
    """The regularised solve plus refinement solves the exact KKT system of
    the active set."""
    rng = np.random.default_rng(5)
    n, m = 6, 5
    P = Dense(jnp.asarray(_spd(rng, n, 0.0)))
    A = Dense(jnp.asarray(rng.standard_normal((m, n))))
    active = jnp.asarray([True, False, True, True, False])
    r1, r2 = rng.standard_normal(n), np.where(active, rng.standard_normal(m), 0.0)
    f = kkt.active_factor("cholesky", P, A, active, 1e-6)
    x, y = kkt.active_solve("cholesky", f, P, A, active, 1e-6, jnp.asarray(r1), jnp.asarray(r2), 5)
    Pd, Ad, w = np.asarray(P.matrix), np.asarray(A.matrix), np.asarray(active, float)
    np.testing.assert_allclose(Pd @ x + Ad.T @ (w * y), r1, atol=1e-9)
    np.testing.assert_allclose((Ad @ x)[np.asarray(active)], r2[np.asarray(active)], atol=1e-9)
    assert np.all(np.asarray(y)[~np.asarray(active)] == 0)


@pytest.mark.parametrize("backend", ["cholesky", "inverse"])
def test_active_set_solve_in_float32_matches_float64(backend):
    """float32, with P's curvature (1e-3) far below A's rows (unit norm), as
    in the Ruiz-scaled whole-body QP: the refined solve matches NumPy's
    float64 solve of the exact KKT system of the same (rounded) data. With
    the dual block regularised by delta = 1e-6 the eliminated matrix
    ``P + delta I + A_W^T A_W / delta`` rounds to an indefinite one there."""
    rng = np.random.default_rng(7)
    n, m = 8, 6
    a = rng.standard_normal((m, n))
    P32 = (1e-3 * _spd(rng, n, 0.1) / n).astype(np.float32)
    A32 = (a / np.linalg.norm(a, axis=1, keepdims=True)).astype(np.float32)
    active = np.array([True, True, False, True, False, True])
    r1, r2 = rng.standard_normal(n).astype(np.float32), np.where(active, rng.standard_normal(m), 0.0).astype(np.float32)
    P, A = Dense(jnp.asarray(P32)), Dense(jnp.asarray(A32))
    f = kkt.active_factor(backend, P, A, jnp.asarray(active), jnp.float32(1e-6))
    x, y = kkt.active_solve(backend, f, P, A, jnp.asarray(active), jnp.float32(1e-6), jnp.asarray(r1), jnp.asarray(r2), 5)
    assert x.dtype == jnp.float32 and y.dtype == jnp.float32
    Pd, Ad, w = P32.astype(float), A32.astype(float), np.diag(active.astype(float))
    exact = np.linalg.solve(np.block([[Pd, Ad.T @ w], [w @ Ad, w - np.eye(m)]]), np.concatenate([r1, r2]))
    np.testing.assert_allclose(x, exact[:n], rtol=1e-3, atol=1e-3 * np.abs(exact[:n]).max())
    np.testing.assert_allclose(y, exact[n:], rtol=1e-3, atol=1e-3 * np.abs(exact[n:]).max())


def test_ruiz_equilibrates_the_kkt_matrix():
    rng = np.random.default_rng(6)
    P, q, A, l, u = problems.feasible(rng, 8, 12, 2)
    P = P * np.outer(np.logspace(-3, 3, 8), np.logspace(-3, 3, 8))
    A = A * np.logspace(-2, 2, 12)[:, None]
    sc = scaling.ruiz(Dense(jnp.asarray(P)), jnp.asarray(q), Dense(jnp.asarray(A)), 25)
    Ps, qs, As, ls, us = scaling.apply_scaling(sc, Dense(jnp.asarray(P)), jnp.asarray(q), Dense(jnp.asarray(A)), jnp.asarray(l), jnp.asarray(u))
    D, E, c = (np.asarray(v) for v in (sc.D, sc.E, sc.c))
    np.testing.assert_allclose(Ps.matrix, c * D[:, None] * P * D[None, :], rtol=1e-12)
    np.testing.assert_allclose(As.matrix, E[:, None] * A * D[None, :], rtol=1e-12)
    kkt_matrix = np.block([[np.asarray(Ps.matrix) / c, np.asarray(As.matrix).T], [np.asarray(As.matrix), np.zeros((12, 12))]])
    norms = np.abs(kkt_matrix).max(axis=0)
    assert norms.max() / norms.min() < 3.0
    assert np.abs(P).max(axis=0).max() / np.abs(P).max(axis=0).min() > 1e5


def _ruiz_reference(P, q, A, passes):
    """OSQP's Ruiz passes in NumPy (float64), every pass run."""
    def limit(v):
        return np.where(v < scaling.MIN_SCALING, 1.0, np.minimum(v, scaling.MAX_SCALING))

    D, E, c = np.ones(P.shape[0]), np.ones(A.shape[0]), 1.0
    for _ in range(passes):
        d = 1 / np.sqrt(limit(np.maximum(np.abs(P).max(axis=0), np.abs(A).max(axis=0))))
        e = 1 / np.sqrt(limit(np.abs(A).max(axis=1)))
        P, A, q = d[:, None] * P * d[None, :], e[:, None] * A * d[None, :], d * q
        gamma = 1 / limit(max(np.abs(P).max(axis=0).mean(), np.abs(q).max()))
        P, q = gamma * P, gamma * q
        D, E, c = D * d, E * e, c * gamma
    return D, E, c


def test_ruiz_matches_every_pass_run_and_stops_at_a_fixed_point():
    rng = np.random.default_rng(7)
    P, q, A, _, _ = problems.feasible(rng, 8, 12, 2)
    wide = P * np.outer(np.logspace(-3, 3, 8), np.logspace(-3, 3, 8)), q, A * np.logspace(-2, 2, 12)[:, None]
    # Column norms below MIN_SCALING everywhere (the condensed MPC's case): only the cost scale moves.
    tiny = 1e-6 * P, 3 * q, 1e-5 * A
    one = jax.jit(lambda P, q, A: scaling.ruiz(Dense(P), q, Dense(A), 10))
    for P_, q_, A_ in (wide, tiny):
        sc = one(*(jnp.asarray(v) for v in (P_, q_, A_)))
        for got, want in zip((sc.D, sc.E, sc.c), _ruiz_reference(P_, q_, A_, 10)):
            np.testing.assert_allclose(got, want, rtol=1e-12)
    sc = scaling.ruiz(Dense(jnp.asarray(tiny[0])), jnp.asarray(tiny[1]), Dense(jnp.asarray(tiny[2])), 10)
    assert np.all(np.asarray(sc.D) == 1) and np.all(np.asarray(sc.E) == 1) and float(sc.c) != 1
    # Under vmap each member keeps its own factors: the one at a fixed point stops, the other goes on.
    batch = [jnp.asarray(np.stack([a, b])) for a, b in zip(wide, tiny)]
    sb = jax.vmap(one)(*batch)
    for i, member in enumerate((wide, tiny)):
        for got, want in zip((sb.D[i], sb.E[i], sb.c[i]), _ruiz_reference(*member, 10)):
            np.testing.assert_allclose(got, want, rtol=1e-12)


def _staged_problem(rng, stages=6, s=4, r=5):
    """A random staged QP (block-diagonal P, block-bidiagonal A) with a
    feasible point and equality rows."""
    diag = rng.standard_normal((stages, r, s))
    sub = rng.standard_normal((stages, r, s))
    A = BlockBidiagonal(diag=jnp.asarray(diag), sub=jnp.asarray(sub))
    pb = rng.standard_normal((stages, s, s))
    P = BlockDiagonal(jnp.asarray(pb @ np.swapaxes(pb, 1, 2) / s + 0.1 * np.eye(s)))
    Ad = np.asarray(A.to_dense())
    ax = Ad @ rng.standard_normal(stages * s)
    l = ax - rng.random(stages * r)
    u = ax + rng.random(stages * r)
    eq = np.arange(stages * r) % r == 0
    l[eq] = u[eq] = ax[eq]
    return P, 3 * rng.standard_normal(stages * s), A, l, u


def test_banded_solve_matches_dense_solve_and_osqp():
    osqp = pytest.importorskip("osqp")
    sparse = pytest.importorskip("scipy.sparse")
    rng = np.random.default_rng(7)
    P, q, A, l, u = _staged_problem(rng)
    kw = dict(eps_abs=1e-9, eps_rel=1e-9, max_iter=10000, polish=True)
    banded = qp.solve(P, q, A, l, u, kkt="banded", **kw)
    dense = qp.solve(np.asarray(P.to_dense()), q, np.asarray(A.to_dense()), l, u, kkt="cholesky", **kw)
    assert int(banded.status) == int(dense.status) == qp.SOLVED
    np.testing.assert_allclose(banded.x, dense.x, rtol=1e-7, atol=1e-8)
    s = osqp.OSQP()
    s.setup(sparse.csc_matrix(np.triu(np.asarray(P.to_dense()))), q, sparse.csc_matrix(np.asarray(A.to_dense())), l, u,
            eps_abs=1e-10, eps_rel=1e-10, max_iter=100000, polishing=True, verbose=False)
    ref = s.solve(raise_error=False)
    assert np.linalg.norm(np.asarray(banded.x) - ref.x) / np.linalg.norm(ref.x) < 1e-6


def test_block_diagonal_constraints_match_dense():
    """The condensed MPC's form (dense P, block-diagonal A) gives the dense
    answer, with the default ('auto' -> 'inverse') back-end."""
    rng = np.random.default_rng(8)
    P, q, A, l, u = problems.feasible(rng, 12, 16, 0)
    blocks = rng.standard_normal((4, 4, 3))
    A_op = BlockDiagonal(jnp.asarray(blocks))
    Ad = np.asarray(A_op.to_dense())
    ax = Ad @ rng.standard_normal(12)
    l, u = ax - rng.random(16), ax + rng.random(16)
    kw = dict(eps_abs=1e-9, eps_rel=1e-9, max_iter=10000)
    a = qp.solve(P, q, A_op, l, u, **kw)
    b = qp.solve(P, q, Ad, l, u, **kw)
    assert int(a.status) == qp.SOLVED
    np.testing.assert_allclose(a.x, b.x, rtol=1e-7, atol=1e-8)


def test_workspace_reuse_for_a_new_linear_cost():
    rng = np.random.default_rng(9)
    P, q, A, l, u = problems.feasible(rng, 10, 15, 3)
    kw = dict(eps_abs=1e-9, eps_rel=1e-9, max_iter=10000)
    first = qp.solve(P, q, A, l, u, **kw)
    q2 = q + 0.3 * rng.standard_normal(q.shape)
    fresh = qp.solve(P, q2, A, l, u, **kw)
    reused = qp.solve(P, q2, A, l, u, workspace=first.workspace, **kw)
    assert int(reused.status) == qp.SOLVED
    np.testing.assert_allclose(reused.x, fresh.x, rtol=1e-6, atol=1e-7)
