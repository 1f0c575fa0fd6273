"""The rod's banded Hessian: assembled per stencil, grouped into a block-tridiagonal matrix,
factorised (block ``L D L^T``, Cholesky's where it is positive definite) and solved as a
``lax.scan`` along the rod (pure JAX), and its
dense numpy twins for the tests.

A stencil (:func:`~jaxcath.mechanics.rod.stencil_energy`) spans the blocks ``q_{i-1}, q_i,
q_{i+1}`` (4 unknowns each), so it couples ``q_{i-1}`` with ``q_{i+1}``: in 4x4 blocks the
Hessian is block-*penta*diagonal (:class:`Banded`: the diagonal, first and second
sub-diagonal). Pairing consecutive blocks into 8x8 super-blocks (nodes ``2k, 2k + 1``) makes
it block-tridiagonal (:func:`pair_blocks`): any three consecutive nodes lie in at most two
consecutive pairs. The factorisation is then ``M = ceil((N + 1) / 2)`` factorisations of 8x8
Schur complements, O(N) work and memory, never a dense (4 (N + 1))^2 matrix. It is an
unpivoted ``L D L^T`` rather than Cholesky's ``L L^T``: the same numbers for a positive definite
matrix, and for an indefinite one (a rod past a bifurcation) still the Newton step and, from the
pivots' signs, the number of unstable modes.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.linalg import solve_triangular

__all__ = [
    "Banded",
    "assemble",
    "fix",
    "damp",
    "pair_blocks",
    "pair_vector",
    "unpair_vector",
    "ldl",
    "Factor",
    "factor",
    "solve_factored",
    "dense_banded",
    "dense_pairs",
    "solve_dense",
]


class Banded(NamedTuple):
    """A symmetric block-pentadiagonal matrix in 4x4 blocks (its lower half).

    d0 : (K, 4, 4) the diagonal blocks ``H[j, j]``; d1 : (K - 1, 4, 4) ``H[j + 1, j]``;
    d2 : (K - 2, 4, 4) ``H[j + 2, j]`` (K = N + 1 blocks).
    """

    d0: Any
    d1: Any
    d2: Any


def assemble(h: jax.Array, index: np.ndarray, n_blocks: int, node_h: jax.Array | None = None) -> Banded:
    """Scatter stencil Hessians into the banded form.

    Parameters
    ----------
    h : (S, 3, 4, 3, 4) float
        Each stencil's Hessian in its blocks ``index[s] = (i - 1, i, i + 1)``.
    index : (S, 3) int (numpy, static)
        Consecutive blocks; stencil s's second sub-diagonal block is ``d2[index[s, 0]]``.
    n_blocks : int
        K.
    node_h : (K, 3, 3) float, optional
        Per-node Hessians of a position-only term, added to the diagonal blocks' 3x3 parts.
    """
    dt = h.dtype
    i0, i1, i2 = index[:, 0], index[:, 1], index[:, 2]
    d0 = jnp.zeros((n_blocks, 4, 4), dt)
    d0 = d0.at[i0].add(h[:, 0, :, 0, :]).at[i1].add(h[:, 1, :, 1, :]).at[i2].add(h[:, 2, :, 2, :])
    d1 = jnp.zeros((n_blocks - 1, 4, 4), dt).at[i0].add(h[:, 1, :, 0, :]).at[i1].add(h[:, 2, :, 1, :])
    d2 = jnp.zeros((n_blocks - 2, 4, 4), dt).at[i0].add(h[:, 2, :, 0, :])
    if node_h is not None:
        d0 = d0.at[:, :3, :3].add(node_h)
    return Banded(d0, d1, d2)


def fix(H: Banded, free: np.ndarray) -> Banded:
    """``H`` with the fixed unknowns' rows and columns zeroed and their diagonal 1 (``free``
    (K, 4) bool, numpy): the solve then leaves them where they are (a step of 0)."""
    f = jnp.asarray(free, H.d0.dtype)
    d0 = H.d0 * f[:, :, None] * f[:, None, :] + jnp.asarray(np.eye(4)[None] * ~free[:, :, None], H.d0.dtype)
    d1 = H.d1 * f[1:, :, None] * f[:-1, None, :]
    d2 = H.d2 * f[2:, :, None] * f[:-2, None, :]
    return Banded(d0, d1, d2)


def damp(H: Banded, mu: jax.Array, scale: jax.Array) -> Banded:
    """``H + mu diag(scale)`` (``scale`` (K, 4) >= 0: Levenberg-Marquardt's scaled damping)."""
    eye = jnp.eye(4, dtype=H.d0.dtype)
    return H._replace(d0=H.d0 + mu * scale[:, :, None] * eye[None])


def _pad_blocks(H: Banded) -> Banded:
    """``H`` with an identity block appended when K is odd (a placeholder node, decoupled)."""
    K = H.d0.shape[0]
    if K % 2 == 0:
        return H
    dt = H.d0.dtype
    z = jnp.zeros((1, 4, 4), dt)
    return Banded(
        jnp.concatenate([H.d0, jnp.eye(4, dtype=dt)[None]]),
        jnp.concatenate([H.d1, z]),
        jnp.concatenate([H.d2, z]),
    )


def pair_blocks(H: Banded) -> tuple[jax.Array, jax.Array]:
    """The block-tridiagonal form in 8x8 super-blocks (nodes ``2k, 2k + 1``).

    Returns
    -------
    D : (M, 8, 8) float
        Diagonal super-blocks, ``M = ceil(K / 2)`` (an odd K gets an identity placeholder).
    B : (M - 1, 8, 8) float
        Sub-diagonal super-blocks ``A[k + 1, k]``.
    """
    H = _pad_blocks(H)
    d0, d1, d2 = H.d0, H.d1, H.d2
    M = d0.shape[0] // 2
    a, b = d0[0::2], d0[1::2]
    c = d1[0::2]  # H[2k + 1, 2k]
    D = jnp.concatenate([jnp.concatenate([a, jnp.swapaxes(c, 1, 2)], axis=2), jnp.concatenate([c, b], axis=2)], axis=1)
    # A[k + 1, k]: rows 2k + 2, 2k + 3; columns 2k, 2k + 1
    top = jnp.concatenate([d2[0::2][: M - 1], d1[1::2][: M - 1]], axis=2)
    bottom = jnp.concatenate([jnp.zeros_like(d2[1::2][: M - 1]), d2[1::2][: M - 1]], axis=2)
    return D, jnp.concatenate([top, bottom], axis=1)


def pair_vector(v: jax.Array) -> jax.Array:
    """(K, 4) -> (M, 8): a vector in the super-block layout (zero-padded for odd K)."""
    K = v.shape[0]
    if K % 2:
        v = jnp.concatenate([v, jnp.zeros((1, 4), v.dtype)])
    return v.reshape(-1, 8)


def unpair_vector(v: jax.Array, K: int) -> jax.Array:
    """(M, 8) -> (K, 4), the inverse of :func:`pair_vector`."""
    return v.reshape(-1, 4)[:K]


def ldl(A: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Unpivoted ``A = L diag(d) L^T`` of a symmetric ``A`` (n, n) (its lower triangle is read):
    ``L`` (n, n) unit lower triangular, ``d`` (n,) the pivots. For a positive definite ``A`` it
    is Cholesky's factorisation (``d > 0``); for an indefinite one the pivots' signs give the
    inertia (Sylvester), and the solve is still exact where no pivot vanishes (a zero pivot is
    replaced by the smallest normal number: a singular ``A`` gives a huge, finite step, which the
    line search rejects)."""
    n = A.shape[0]
    tiny = float(jnp.finfo(A.dtype).tiny)
    L = jnp.eye(n, dtype=A.dtype)
    d = jnp.zeros((n,), A.dtype)
    for j in range(n):  # n = 8, static: unrolled
        dj = A[j, j] - jnp.sum(L[j, :j] ** 2 * d[:j])
        dj = jnp.where(dj == 0, tiny, dj)
        d = d.at[j].set(dj)
        if j + 1 < n:
            col = (A[j + 1 :, j] - (L[j + 1 :, :j] * d[:j]) @ L[j, :j]) / dj
            L = L.at[j + 1 :, j].set(col)
    return L, d


def _ldl_solve(L: jax.Array, d: jax.Array, b: jax.Array) -> jax.Array:
    """``(L diag(d) L^T)^{-1} b`` for ``b`` (n,) or (n, m)."""
    y = solve_triangular(L, b, lower=True, unit_diagonal=True)
    y = y / (d if b.ndim == 1 else d[:, None])
    return solve_triangular(L, y, lower=True, trans=1, unit_diagonal=True)


class Factor(NamedTuple):
    """A block ``L D L^T`` factorisation of a block-tridiagonal matrix (:func:`factor`).

    L : (M, n, n) and d : (M, n), each Schur complement's own ``L diag(d) L^T``; W : (M - 1, n, n)
    the sub-diagonal blocks ``B_k S_k^{-1}`` of the block-unit-lower factor; negative : () int32,
    the number of negative eigenvalues of the matrix (the pivots' signs); ok : () bool, positive
    definite (every pivot positive and finite).
    """

    L: Any
    d: Any
    W: Any
    negative: Any
    ok: Any


def factor(D: jax.Array, B: jax.Array) -> Factor:
    """Block ``L D L^T`` of the symmetric block-tridiagonal matrix ``(D (M, n, n), B (M - 1, n,
    n))``, a scan along the rod: ``S_0 = D_0``, ``S_{k+1} = D_{k+1} - B_k S_k^{-1} B_k^T``, each
    ``S_k`` factorised by :func:`ldl`. Positive definite exactly where block Cholesky succeeds;
    indefinite matrices are factorised too (the Newton step of a saddle, and its inertia)."""
    L0, d0 = ldl(D[0])

    def step(carry, xs):
        Lk, dk = carry
        Dn, Bk = xs
        W = _ldl_solve(Lk, dk, Bk.T).T  # B_k S_k^{-1} (S_k symmetric)
        Ln, dn = ldl(Dn - W @ Bk.T)
        return (Ln, dn), (Ln, dn, W)

    _, (Ls, ds, W) = jax.lax.scan(step, (L0, d0), (D[1:], B))
    L = jnp.concatenate([L0[None], Ls])
    d = jnp.concatenate([d0[None], ds])
    negative = jnp.sum(d < 0).astype(jnp.int32)
    ok = jnp.all(jnp.isfinite(d)) & jnp.all(d > 0)
    return Factor(L, d, W, negative, ok)


def solve_factored(f: Factor, b: jax.Array) -> jax.Array:
    """``A^{-1} b`` (M, n) from :func:`factor`: forward ``y_{k+1} = b_{k+1} - W_k y_k``, the blocks'
    ``z_k = S_k^{-1} y_k``, backward ``x_k = z_k - W_k^T x_{k+1}``, each a scan along the rod."""

    def forward(y_prev, xs):
        Wk, bk = xs
        y = bk - Wk @ y_prev
        return y, y

    _, ys = jax.lax.scan(forward, b[0], (f.W, b[1:]))
    y = jnp.concatenate([b[:1], ys])
    z = jax.vmap(_ldl_solve)(f.L, f.d, y)

    def backward(x_next, xs):
        Wk, zk = xs
        x = zk - Wk.T @ x_next
        return x, x

    _, xs = jax.lax.scan(backward, z[-1], (f.W, z[:-1]), reverse=True)
    return jnp.concatenate([xs, z[-1:]])


def dense_banded(H: Banded) -> np.ndarray:
    """The full symmetric (4K, 4K) matrix of ``H`` (numpy; tests only)."""
    d0, d1, d2 = (np.asarray(a) for a in H)
    K = d0.shape[0]
    A = np.zeros((4 * K, 4 * K))
    for j in range(K):
        A[4 * j : 4 * j + 4, 4 * j : 4 * j + 4] = d0[j]
    for off, d in ((1, d1), (2, d2)):
        for j in range(K - off):
            r, c = 4 * (j + off), 4 * j
            A[r : r + 4, c : c + 4] = d[j]
            A[c : c + 4, r : r + 4] = d[j].T
    return A


def dense_pairs(D, B) -> np.ndarray:
    """The full symmetric matrix of a block-tridiagonal ``(D, B)`` (numpy; tests only)."""
    D, B = np.asarray(D), np.asarray(B)
    M, n = D.shape[0], D.shape[1]
    A = np.zeros((M * n, M * n))
    for k in range(M):
        A[k * n : (k + 1) * n, k * n : (k + 1) * n] = D[k]
    for k in range(M - 1):
        A[(k + 1) * n : (k + 2) * n, k * n : (k + 1) * n] = B[k]
        A[k * n : (k + 1) * n, (k + 1) * n : (k + 2) * n] = B[k].T
    return A


def solve_dense(D, B, b) -> np.ndarray:
    """The dense numpy twin of :func:`factor` + :func:`solve_factored`: ``A^{-1} b`` (M, n)."""
    b = np.asarray(b)
    return np.linalg.solve(dense_pairs(D, B), b.reshape(-1)).reshape(b.shape)
