"""Matrices of the QP as structured linear operators.

``P`` and ``A`` are handed to the solver either as dense arrays or as one of
these pytrees, which keep only their nonzero blocks:

* :class:`Dense` -- any matrix.
* :class:`BlockDiagonal` -- ``k`` blocks of shape ``(r, c)`` on the
  diagonal, e.g. the friction pyramids of the condensed MPC (eq. 78's ``G``
  per foot and step) or a block-diagonal Hessian.
* :class:`BlockBidiagonal` -- ``N`` row stages of ``r`` rows over ``N``
  column stages of ``s`` columns; row stage ``k`` touches column stages
  ``k`` and ``k - 1``. This is the seed's sparse MPC (eqs. 70-78) with the
  variables ordered by stage, ``(f_k, X_{k+1})``: the dynamics rows of step
  ``k`` (eq. 67) read ``X_k`` from the previous stage.

Every operator offers the products the ADMM iteration needs (``matvec``,
``rmatvec``), the norms Ruiz equilibration needs, diagonal scaling, the Gram
term ``A^T diag(w) A`` (dense, or as block-tridiagonal stages for the
``'banded'`` back-end) and a dense copy. All are linear in the leaves, so a
tangent of an operator is an operator of the same kind.
"""

import jax.numpy as jnp

from jaxmpc.pytree import pytree_dataclass

__all__ = ["Dense", "BlockDiagonal", "BlockBidiagonal", "as_operator", "is_operator"]


@pytree_dataclass
class Dense:
    """A dense matrix.

    Attributes:
      matrix: (r, c) array.
    """

    matrix: jnp.ndarray

    @property
    def shape(self):
        return self.matrix.shape

    @property
    def dtype(self):
        return self.matrix.dtype

    def matvec(self, x):
        return self.matrix @ x

    def rmatvec(self, y):
        return self.matrix.T @ y

    def abs_row_max(self):
        return jnp.max(jnp.abs(self.matrix), axis=1)

    def abs_col_max(self):
        return jnp.max(jnp.abs(self.matrix), axis=0)

    def scale(self, row, col):
        """``diag(row) M diag(col)``."""
        return Dense(row[:, None] * self.matrix * col[None, :])

    def map(self, fn):
        """The operator with ``fn`` applied to its stored entries."""
        return Dense(fn(self.matrix))

    def to_dense(self):
        return self.matrix

    def gram(self, w):
        """``M^T diag(w) M``, dense."""
        return self.matrix.T @ (w[:, None] * self.matrix)

    def symmetrize(self):
        return Dense(0.5 * (self.matrix + self.matrix.T))

    def bytes_per_product(self):
        """Bytes of stored entries one product reads."""
        return self.matrix.size * self.matrix.dtype.itemsize


def _group_square(blocks, stages):
    """(k, c, c) diagonal blocks grouped into (stages, s, s) stage blocks."""
    k, c, _ = blocks.shape
    if k % stages:
        raise ValueError(f"{k} diagonal blocks do not split into {stages} stages")
    per = k // stages
    eye = jnp.eye(per, dtype=blocks.dtype)
    grouped = jnp.einsum("pq,kpij->kpiqj", eye, blocks.reshape(stages, per, c, c))
    return grouped.reshape(stages, per * c, per * c)


@pytree_dataclass
class BlockDiagonal:
    """A block-diagonal matrix of ``k`` blocks of shape ``(r, c)``.

    Attributes:
      blocks: (k, r, c) array; the matrix is (k r, k c).
    """

    blocks: jnp.ndarray

    @classmethod
    def from_dense(cls, matrix, count):
        """The ``count`` diagonal blocks of a dense matrix whose rows and
        columns split evenly into ``count`` blocks (entries off the blocks
        are dropped)."""
        rows, cols = matrix.shape
        if rows % count or cols % count:
            raise ValueError(f"a {rows} x {cols} matrix does not split into {count} diagonal blocks")
        r, c = rows // count, cols // count
        k = jnp.arange(count)
        blocks = matrix.reshape(count, r, count, c)[k, :, k, :]
        return cls(blocks)

    @property
    def shape(self):
        k, r, c = self.blocks.shape
        return (k * r, k * c)

    @property
    def dtype(self):
        return self.blocks.dtype

    def matvec(self, x):
        k, r, c = self.blocks.shape
        return jnp.einsum("kij,kj->ki", self.blocks, x.reshape(k, c)).reshape(k * r)

    def rmatvec(self, y):
        k, r, c = self.blocks.shape
        return jnp.einsum("kij,ki->kj", self.blocks, y.reshape(k, r)).reshape(k * c)

    def abs_row_max(self):
        return jnp.max(jnp.abs(self.blocks), axis=2).reshape(-1)

    def abs_col_max(self):
        return jnp.max(jnp.abs(self.blocks), axis=1).reshape(-1)

    def scale(self, row, col):
        k, r, c = self.blocks.shape
        return BlockDiagonal(self.blocks * row.reshape(k, r, 1) * col.reshape(k, 1, c))

    def map(self, fn):
        return BlockDiagonal(fn(self.blocks))

    def to_dense(self):
        k, r, c = self.blocks.shape
        eye = jnp.eye(k, dtype=self.blocks.dtype)
        return jnp.einsum("kl,kij->kilj", eye, self.blocks).reshape(k * r, k * c)

    def gram_blocks(self, w):
        """The (k, c, c) diagonal blocks of ``M^T diag(w) M``."""
        k, r, c = self.blocks.shape
        return jnp.einsum("kij,ki,kil->kjl", self.blocks, w.reshape(k, r), self.blocks)

    def gram(self, w):
        return BlockDiagonal(self.gram_blocks(w)).to_dense()

    def gram_stages(self, w, stages):
        """``M^T diag(w) M`` as block-tridiagonal stages ``(diag, sub)``,
        each (stages, s, s); ``sub`` is zero."""
        diag = _group_square(self.gram_blocks(w), stages)
        return diag, jnp.zeros_like(diag)

    def stage_blocks(self, stages):
        """The (square-block) matrix as (stages, s, s) diagonal stage blocks."""
        k, r, c = self.blocks.shape
        if r != c:
            raise ValueError(f"stage blocks need square blocks, got ({r}, {c})")
        return _group_square(self.blocks, stages)

    def symmetrize(self):
        return BlockDiagonal(0.5 * (self.blocks + jnp.swapaxes(self.blocks, 1, 2)))

    def bytes_per_product(self):
        return self.blocks.size * self.blocks.dtype.itemsize


@pytree_dataclass
class BlockBidiagonal:
    """Row stage ``k`` is ``diag[k] x_k + sub[k] x_{k-1}`` (``sub[0]`` unused).

    Attributes:
      diag: (N, r, s) blocks on the stage diagonal.
      sub: (N, r, s) blocks one column stage to the left; ``sub[0]`` is
        ignored (it must be finite: it meets a zero block).
    """

    diag: jnp.ndarray
    sub: jnp.ndarray

    @classmethod
    def from_dense(cls, matrix, stages):
        """The stage blocks of a dense matrix whose rows and columns split
        evenly into ``stages`` (entries outside the two block diagonals are
        dropped)."""
        rows, cols = matrix.shape
        if rows % stages or cols % stages:
            raise ValueError(f"a {rows} x {cols} matrix does not split into {stages} stages")
        r, s = rows // stages, cols // stages
        tiles = matrix.reshape(stages, r, stages, s)
        k = jnp.arange(stages)
        diag = tiles[k, :, k, :]
        sub = tiles[k, :, jnp.maximum(k - 1, 0), :].at[0].set(0)
        return cls(diag=diag, sub=sub)

    @property
    def shape(self):
        n, r, s = self.diag.shape
        return (n * r, n * s)

    @property
    def dtype(self):
        return self.diag.dtype

    @property
    def stages(self):
        return self.diag.shape[0]

    def _sub(self):
        return self.sub[1:]

    def matvec(self, x):
        n, r, s = self.diag.shape
        xs = x.reshape(n, s)
        # Shifted copies instead of scatter-adds: sub[0] meets a zero block.
        prev = jnp.concatenate([jnp.zeros_like(xs[:1]), xs[:-1]], axis=0)
        y = jnp.einsum("kij,kj->ki", self.diag, xs) + jnp.einsum("kij,kj->ki", self.sub, prev)
        return y.reshape(n * r)

    def rmatvec(self, y):
        n, r, s = self.diag.shape
        ys = y.reshape(n, r)
        t = jnp.einsum("kij,ki->kj", self.sub, ys)
        x = jnp.einsum("kij,ki->kj", self.diag, ys) + jnp.concatenate([t[1:], jnp.zeros_like(t[:1])], axis=0)
        return x.reshape(n * s)

    def abs_row_max(self):
        rows = jnp.max(jnp.abs(self.diag), axis=2)
        rows = rows.at[1:].max(jnp.max(jnp.abs(self._sub()), axis=2))
        return rows.reshape(-1)

    def abs_col_max(self):
        cols = jnp.max(jnp.abs(self.diag), axis=1)
        cols = cols.at[:-1].max(jnp.max(jnp.abs(self._sub()), axis=1))
        return cols.reshape(-1)

    def scale(self, row, col):
        n, r, s = self.diag.shape
        rs = row.reshape(n, r, 1)
        cs = col.reshape(n, 1, s)
        diag = self.diag * rs * cs
        sub = self.sub.at[1:].set(self._sub() * rs[1:] * cs[:-1])
        return BlockBidiagonal(diag=diag, sub=sub)

    def map(self, fn):
        return BlockBidiagonal(diag=fn(self.diag), sub=fn(self.sub))

    def to_dense(self):
        n, r, s = self.diag.shape
        eye = jnp.eye(n, dtype=self.dtype)
        low = jnp.eye(n, k=-1, dtype=self.dtype)
        sub = self.sub.at[0].set(0)
        dense = jnp.einsum("kl,kij->kilj", eye, self.diag) + jnp.einsum("kl,kij->kilj", low, sub)
        return dense.reshape(n * r, n * s)

    def gram_stages(self, w, stages=None):
        """``M^T diag(w) M`` as block-tridiagonal stages ``(diag, sub)``:
        ``diag[k] = D_k^T W_k D_k + S_{k+1}^T W_{k+1} S_{k+1}`` and
        ``sub[k] = D_k^T W_k S_k`` (block (k, k - 1); ``sub[0] = 0``)."""
        n, r, s = self.diag.shape
        if stages not in (None, n):
            raise ValueError(f"this operator has {n} stages, not {stages}")
        ws = w.reshape(n, r)
        g = jnp.einsum("kij,ki,kil->kjl", self.diag, ws, self.diag)
        sub = self._sub()
        g = g.at[:-1].add(jnp.einsum("kij,ki,kil->kjl", sub, ws[1:], sub))
        off = jnp.einsum("kij,ki,kil->kjl", self.diag[1:], ws[1:], sub)
        off = jnp.concatenate([jnp.zeros_like(off[:1]), off], axis=0)
        return g, off

    def gram(self, w):
        m = self.to_dense()
        return m.T @ (w[:, None] * m)

    def symmetrize(self):
        raise ValueError("a BlockBidiagonal operator cannot be a Hessian P; use BlockDiagonal or Dense")

    def bytes_per_product(self):
        return (self.diag.size + self.sub.size) * self.diag.dtype.itemsize


_OPERATORS = (Dense, BlockDiagonal, BlockBidiagonal)


def is_operator(m) -> bool:
    """True for the operator pytrees of this module."""
    return isinstance(m, _OPERATORS)


def as_operator(m, dtype=None):
    """An operator for ``m``: operators pass through (cast to ``dtype``),
    2-D arrays become :class:`Dense`.

    Raises:
      ValueError: ``m`` is neither an operator nor a 2-D array.
    """
    if is_operator(m):
        return m if dtype is None else m.map(lambda v: jnp.asarray(v, dtype))
    arr = jnp.asarray(m, dtype)
    if arr.ndim != 2:
        raise ValueError(f"a matrix must be 2-D or a jaxmpc.qp operator, got an array of shape {arr.shape}")
    return Dense(arr)
