"""Asymmetric Least Squares (ALS) baseline with an O(n) pentadiagonal solver in JAX.

Eilers & Boelens (2005): the baseline z of a signal y minimises

    S(z) = sum_i w_i (y_i - z_i)^2 + lam * sum_i (z_i - 2 z_{i+1} + z_{i+2})^2,

that is, z solves (W + lam D^T D) z = W y with D the second-difference matrix. The weights
are asymmetric, w_i = p where y_i > z_i and 1 - p elsewhere, recomputed from the last z a
fixed number of times. The paper's prominence is the filtered force minus this baseline at
the peak instant ("Lateral sweep", ref. [51]).

Why hand-written: W + lam D^T D is symmetric positive definite and pentadiagonal, and
no JAX library solves banded systems; a dense solve is O(n^3) and scipy's banded solvers
cannot run inside jit / vmap. Two O(n) solvers, each two ``lax.scan`` passes:

* :func:`solve_pentadiagonal_spd`, a banded LDL^T factorisation of the normal equations
  (the method of pybaselines and of Eilers' code): fast, and exact to ~1e-8 in float64,
  but its error grows with cond(W + lam D^T D) ~ 16 lam / min(w) (1e9 for lam = 1e6,
  p = 0.01), so in float32 it returns garbage at the lambdas baselines need;
* :func:`whittaker_solve_qr`, banded Givens QR of the stacked least-squares problem
  [sqrt(W); sqrt(lam) D] z = [sqrt(W) y; 0], whose condition number is the square root of
  the normal equations', so float32 keeps ~1e-5 relative accuracy there.

:func:`asls_baseline` picks LDL^T for float64 input and QR for float32 (``method="auto"``),
and solves for y minus its mean (exact: D annihilates constants) to spare float32 digits.

Iteration count, as pybaselines counts it: ``pybaselines.whittaker.asls(y, lam, p,
max_iter=m, tol=0)`` solves m + 1 times (weights 1, then m reweightings) and returns the
last solve; :func:`asls_baseline` with ``n_iter=m`` does the same, so the two agree
(tol = 0 never stops pybaselines early; converged weights leave the result unchanged).

A mask (weights fixed at 0) restricts the fit to a window without changing the shapes:
with zero weights outside it, the minimiser inside equals the ALS baseline of the window
alone (the outside extends it linearly at no cost), which keeps a jitted pipeline's shapes
static while the sweeping period varies.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float


def second_difference_penalty(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Diagonals of D^T D for the (n - 2, n) second-difference matrix D, float64.

    Returns:
        (main, sub1, sub2), each shape (n,), aligned by row: ``sub1[i] = (D^T D)[i, i-1]``
        (0 for i = 0) and ``sub2[i] = (D^T D)[i, i-2]`` (0 for i < 2).
    """
    if n < 3:
        raise ValueError(f"ALS y: expected at least 3 samples, got {n}")
    ones = np.ones(n - 2)
    main = np.convolve(ones, [1.0, 4.0, 1.0])
    sub1 = np.concatenate([[0.0], np.convolve(ones, [-2.0, -2.0])])
    sub2 = np.concatenate([[0.0, 0.0], ones])
    return main, sub1, sub2


def solve_pentadiagonal_spd(
    main: Float[Array, " n"],
    sub1: Float[Array, " n"],
    sub2: Float[Array, " n"],
    rhs: Float[Array, " n"],
) -> Float[Array, " n"]:
    """Solve A x = rhs for a symmetric positive definite pentadiagonal A, in O(n).

    A is given by row-aligned diagonals: ``A[i, i] = main[i]``, ``A[i, i-1] = sub1[i]``,
    ``A[i, i-2] = sub2[i]`` (``sub1[0]``, ``sub2[0]``, ``sub2[1]`` are ignored). It is
    factorised as L D L^T (L unit lower triangular with two sub-diagonals l1, l2):

        l2_i = A[i, i-2] / d_{i-2}
        l1_i = (A[i, i-1] - l2_i l1_{i-1} d_{i-2}) / d_{i-1}
        d_i  = A[i, i] - l1_i^2 d_{i-1} - l2_i^2 d_{i-2}

    with the forward substitution fused into the same scan and the back substitution in a
    reverse scan. No pivoting is needed: A is SPD.

    Args:
        main, sub1, sub2: the diagonals, shape (n,).
        rhs: right-hand side, shape (n,).

    Returns:
        x, shape (n,).
    """
    dtype = rhs.dtype
    zero = jnp.zeros((), dtype)
    one = jnp.ones((), dtype)
    sub1 = sub1.at[0].set(0.0)
    sub2 = sub2.at[:2].set(0.0)

    def forward(carry, row):
        d1, d2, l1_prev, u1, u2 = carry
        a0, a1, a2, b = row
        l2 = a2 / d2
        l1 = (a1 - l2 * l1_prev * d2) / d1
        d = a0 - l1 * l1 * d1 - l2 * l2 * d2
        u = b - l1 * u1 - l2 * u2
        return (d, d1, l1, u, u1), (l1, l2, d, u)

    _, (l1, l2, d, u) = jax.lax.scan(
        forward, (one, one, zero, zero, zero), (main, sub1, sub2, rhs), unroll=8
    )
    v = u / d
    l1_next = jnp.concatenate([l1[1:], jnp.zeros((1,), dtype)])
    l2_next2 = jnp.concatenate([l2[2:], jnp.zeros((2,), dtype)])

    def backward(carry, row):
        z1, z2 = carry
        vi, a, b = row
        z = vi - a * z1 - b * z2
        return (z, z1), z

    _, x = jax.lax.scan(backward, (zero, zero), (v, l1_next, l2_next2), reverse=True,
                        unroll=8)
    return x


def _givens(a, b, j: int):
    """Rotate rows a (pivot) and b so that b[j] becomes 0; identity if both are 0."""
    r = jnp.sqrt(a[j] * a[j] + b[j] * b[j])  # plain sqrt: hypot compiles to many ops
    nz = r > 0
    safe = jnp.where(nz, r, 1.0)
    c = jnp.where(nz, a[j] / safe, 1.0)
    s = jnp.where(nz, b[j] / safe, 0.0)
    return c * a + s * b, c * b - s * a


def whittaker_solve_qr(
    w: Float[Array, " n"], y: Float[Array, " n"], lam: float | Float[Array, ""]
) -> Float[Array, " n"]:
    """Solve (W + lam D^T D) z = W y by banded Givens QR of the least-squares form, O(n).

    The rows sqrt(w_i) e_i (rhs sqrt(w_i) y_i) and sqrt(lam) D_i (D_i = e_i - 2 e_{i+1} +
    e_{i+2}, rhs 0) are rotated, in order of their first column, into an upper triangular
    R with two super-diagonals. When row i's two input rows arrive, only R rows i, i+1,
    i+2 can be non-zero in columns i..i+2, so a (3, 4) window [R | Q^T b] is the whole
    scan carry; R row i is final after step i. A reverse scan back-substitutes.

    Args:
        w: non-negative weights, shape (n,), with at least 2 positive.
        y: data, shape (n,).
        lam: smoothness lambda >= 0.

    Returns:
        z, shape (n,).
    """
    n = y.shape[-1]
    dtype = y.dtype
    sqrt_lam = jnp.sqrt(jnp.asarray(lam, dtype))
    sqrt_w = jnp.sqrt(w.astype(dtype))
    has_d = jnp.arange(n) < n - 2
    stencil = jnp.asarray([1.0, -2.0, 1.0, 0.0], dtype)
    zero4 = jnp.zeros((4,), dtype)

    def step(window, row):
        sw, yi, hd = row
        b = zero4.at[0].set(sw).at[3].set(sw * yi)
        r0, b = _givens(window[0], b, 0)
        r1, b = _givens(window[1], b, 1)
        r2, _ = _givens(window[2], b, 2)
        d = jnp.where(hd, sqrt_lam, 0.0) * stencil
        r0, d = _givens(r0, d, 0)
        r1, d = _givens(r1, d, 1)
        r2, _ = _givens(r2, d, 2)

        def shift(r):
            return jnp.stack([r[1], r[2], r[0] * 0.0, r[3]])

        return jnp.stack([shift(r1), shift(r2), zero4]), r0

    _, rows = jax.lax.scan(step, jnp.zeros((3, 4), dtype), (sqrt_w, y, has_d))

    def back(carry, row):
        z1, z2 = carry
        r_ii, r_i1, r_i2, q = row
        z = (q - r_i1 * z1 - r_i2 * z2) / r_ii
        return (z, z1), z

    zero = jnp.zeros((), dtype)
    _, z = jax.lax.scan(back, (zero, zero), (rows[:, 0], rows[:, 1], rows[:, 2], rows[:, 3]),
                        reverse=True)
    return z


@functools.partial(jax.jit, static_argnames=("n_iter", "method"))
def asls_baseline(
    y: Float[Array, " n"],
    lam: float | Float[Array, ""] = 1e6,
    p: float | Float[Array, ""] = 0.01,
    n_iter: int = 5,
    mask: Bool[Array, " n"] | None = None,
    method: str = "auto",
) -> tuple[Float[Array, " n"], Float[Array, " n"]]:
    """ALS baseline (Eilers & Boelens 2005) with a fixed number of reweightings.

    Args:
        y: signal, shape (n,), n >= 3, finite.
        lam: smoothness lambda (dimensionless, per sample of ``y``: at a rate f it acts on a
            time scale of about lam^(1/4) / f seconds).
        p: asymmetry, weight of points above the baseline (0 < p < 1); points below get
            1 - p.
        n_iter: reweightings after the first (unit-weight) solve; pybaselines' max_iter.
        mask: optional, shape (n,): False samples get weight 0 (fit restricted to True);
            needs at least 2 True samples.
        method: "ldl" (:func:`solve_pentadiagonal_spd`), "qr" (:func:`whittaker_solve_qr`)
            or "auto": ldl for float64 input, qr otherwise.

    Returns:
        (baseline, weights): the baseline, shape (n,), and the weights of its last solve.
    """
    if method not in ("auto", "ldl", "qr"):
        raise ValueError(f"ALS method: expected 'auto', 'ldl' or 'qr', got {method!r}")
    n = y.shape[-1]
    main, sub1, sub2 = second_difference_penalty(n)
    dtype = y.dtype
    if method == "auto":
        method = "ldl" if dtype == jnp.float64 else "qr"
    lam = jnp.asarray(lam, dtype)
    p = jnp.asarray(p, dtype)
    m = jnp.ones((n,), dtype) if mask is None else jnp.asarray(mask).astype(dtype)
    # Constants are in the null space of D: solving for y - c and adding c back is exact.
    offset = jnp.sum(m * y) / jnp.maximum(jnp.sum(m), 1.0)
    yc = y - offset
    main = lam * jnp.asarray(main, dtype)
    sub1 = lam * jnp.asarray(sub1, dtype)
    sub2 = lam * jnp.asarray(sub2, dtype)

    def solve(w):
        if method == "ldl":
            return solve_pentadiagonal_spd(main + w, sub1, sub2, w * yc)
        return whittaker_solve_qr(w, yc, lam)

    def reweight(_, carry):
        z, _w = carry
        w = m * jnp.where(yc > z, p, 1.0 - p)
        return solve(w), w

    z, w = jax.lax.fori_loop(0, n_iter, reweight, (solve(m), m))
    return z + offset, w
