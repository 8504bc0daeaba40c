"""The sensor model the controller uses: a table of finite mixtures p_K(F | cell).

One ``MixtureTable`` holds, for one sweep direction, the density of the force peak
prominence F (N) for every stiffness level K and every cell: the ``n_depth`` depths of
the grid and, last, "no nodule". Each density is a finite mixture of one component
family (selected by the static field ``family``):

- ``"normal"``: N(F; loc, scale).
- ``"lognormal"``: log F ~ N(loc, scale); support F > 0.
- ``"truncnormal"``: N(loc, scale) truncated to F >= 0.

Everything here is pure JAX and runs inside jit / vmap. The per-family quadrature
nodes (``expectation_nodes``) are what the information-gain policy integrates with.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import log_ndtr, logsumexp, ndtr, ndtri
from jaxtyping import Array, Float, Int, PRNGKeyArray

FAMILIES = ("normal", "lognormal", "truncnormal")
_LOG_SQRT_2PI = 0.5 * np.log(2.0 * np.pi)


# ---------------------------------------------------------------------------------------
# Component families: log-density, moments, sampling, expectation nodes.
# ---------------------------------------------------------------------------------------


def component_log_prob(family: str, f, loc, scale):
    """Log-density of one component family at F (broadcasting)."""
    if family == "normal":
        z = (f - loc) / scale
        return -0.5 * z * z - jnp.log(scale) - _LOG_SQRT_2PI
    if family == "lognormal":
        pos = f > 0
        logf = jnp.log(jnp.where(pos, f, 1.0))
        z = (logf - loc) / scale
        lp = -0.5 * z * z - jnp.log(scale) - _LOG_SQRT_2PI - logf
        return jnp.where(pos, lp, -jnp.inf)
    if family == "truncnormal":
        z = (f - loc) / scale
        lp = -0.5 * z * z - jnp.log(scale) - _LOG_SQRT_2PI - log_ndtr(loc / scale)
        return jnp.where(f >= 0, lp, -jnp.inf)
    raise ValueError(f"MixtureTable.family: expected one of {FAMILIES}, got {family!r}")


def component_moments(family: str, loc, scale):
    """Mean and variance of one component family (elementwise)."""
    if family == "normal":
        return loc, scale * scale
    if family == "lognormal":
        s2 = scale * scale
        mean = jnp.exp(loc + 0.5 * s2)
        var = jnp.expm1(s2) * jnp.exp(2.0 * loc + s2)
        return mean, var
    if family == "truncnormal":
        alpha = -loc / scale
        # inverse Mills ratio lambda = phi(alpha) / (1 - Phi(alpha)), computed in log space
        log_phi = -0.5 * alpha * alpha - _LOG_SQRT_2PI
        lam = jnp.exp(log_phi - log_ndtr(-alpha))
        mean = loc + scale * lam
        var = scale * scale * (1.0 + alpha * lam - lam * lam)
        return mean, jnp.maximum(var, 0.0)
    raise ValueError(f"MixtureTable.family: expected one of {FAMILIES}, got {family!r}")


def component_sample(family: str, key, loc, scale):
    """One draw from a component (loc, scale scalars or broadcastable arrays)."""
    if family == "normal":
        return loc + scale * jax.random.normal(key, jnp.shape(loc))
    if family == "lognormal":
        return jnp.exp(loc + scale * jax.random.normal(key, jnp.shape(loc)))
    if family == "truncnormal":
        # inverse-CDF draw on the kept tail [Phi(-loc/scale), 1)
        lo = ndtr(-loc / scale)
        u = jax.random.uniform(key, jnp.shape(loc), minval=0.0, maxval=1.0)
        p = lo + u * (1.0 - lo)
        p = jnp.clip(p, jnp.finfo(jnp.result_type(p)).tiny, 1.0 - 1e-7)
        return jnp.maximum(loc + scale * ndtri(p), 0.0)
    raise ValueError(f"MixtureTable.family: expected one of {FAMILIES}, got {family!r}")


def quadrature_points(family: str, loc, scale, z):
    """Points on the F axis placed by a component's own scale (for integrals over F).

    Each component (loc, scale) contributes the points "loc + scale z" mapped into its
    family (exp(.) for lognormal; clipped at 0, with 0 itself, for truncnormal, whose
    density jumps there). The union of all components' points, sorted, is a grid on
    which the trapezoid rule resolves every component, narrow or wide.

    Args:
        family: component family.
        loc, scale: component parameters, shape ``(..., m)`` over m components.
        z: standardised offsets, shape (n_z,).

    Returns:
        Sorted points, shape ``(..., m * n_z)`` (plus one point at 0 for truncnormal).
    """
    z = jnp.asarray(z, jnp.result_type(loc))
    pts = loc[..., None] + scale[..., None] * z
    pts = pts.reshape(pts.shape[:-2] + (-1,))
    if family == "lognormal":
        pts = jnp.exp(pts)
    elif family == "truncnormal":
        pts = jnp.concatenate([jnp.maximum(pts, 0.0), jnp.zeros(pts.shape[:-1] + (1,))], -1)
    elif family != "normal":
        raise ValueError(f"MixtureTable.family: expected one of {FAMILIES}, got {family!r}")
    return jnp.sort(pts, axis=-1)


# ---------------------------------------------------------------------------------------
# The table.
# ---------------------------------------------------------------------------------------


def _is_concrete(x) -> bool:
    return isinstance(x, (np.ndarray, np.generic, float, int, list, tuple)) or (
        isinstance(x, jax.Array) and not isinstance(x, jax.core.Tracer)
    )


@dataclass(frozen=True)
class MixtureTable:
    """Mixture densities p_K(F | cell) for one sweep direction.

    A PyTree: ``weights``, ``means`` and ``scales`` are its leaves, ``family`` is static.
    For ``family="normal"`` ``means``/``scales`` are the component means and standard
    deviations (N); for ``"lognormal"`` they are those of log F; for ``"truncnormal"``
    those of the untruncated normal.

    Args:
        weights: mixture weights, shape (n_stiffness, n_depth + 1, n_components),
            >= 0 and summing to one over components.
        means: component locations, same shape.
        scales: component scales, same shape, > 0.
        family: component family, one of ``FAMILIES``.

    Cell ``n_depth`` (the last along axis 1) is "no nodule".

    Raises:
        ValueError: naming the field, on inconsistent shapes, non-finite values,
            negative or non-normalised weights, non-positive scales, unknown family.
    """

    weights: Float[Array, "n_stiffness n_cell n_components"]
    means: Float[Array, "n_stiffness n_cell n_components"]
    scales: Float[Array, "n_stiffness n_cell n_components"]
    family: str = field(default="normal")

    def __post_init__(self):
        leaves = (self.weights, self.means, self.scales)
        if not all(_is_concrete(x) for x in leaves):
            return  # inside a transformation: validated when built
        if self.family not in FAMILIES:
            raise ValueError(
                f"MixtureTable.family: expected one of {FAMILIES}, got {self.family!r}"
            )
        arrays = {}
        for name, value in zip(("weights", "means", "scales"), leaves, strict=True):
            a = np.asarray(value, dtype=np.float64)
            if a.ndim != 3:
                raise ValueError(
                    f"MixtureTable.{name}: expected shape (n_stiffness, n_depth + 1, "
                    f"n_components), got {a.shape}"
                )
            if not np.all(np.isfinite(a)):
                raise ValueError(f"MixtureTable.{name}: expected finite values, found NaN/inf")
            arrays[name] = a
        shape = arrays["weights"].shape
        for name in ("means", "scales"):
            if arrays[name].shape != shape:
                raise ValueError(
                    f"MixtureTable.{name}: expected the shape of weights {shape}, "
                    f"got {arrays[name].shape}"
                )
        if shape[1] < 2 or shape[2] < 1 or shape[0] < 1:
            raise ValueError(
                f"MixtureTable.weights: expected at least 1 stiffness, 1 depth + no-nodule "
                f"cell and 1 component, got shape {shape}"
            )
        w = arrays["weights"]
        if np.any(w < 0):
            raise ValueError("MixtureTable.weights: expected weights >= 0")
        sums = w.sum(axis=-1)
        if not np.allclose(sums, 1.0, atol=1e-4):
            worst = float(np.max(np.abs(sums - 1.0)))
            raise ValueError(
                f"MixtureTable.weights: expected weights summing to 1 over components, "
                f"worst deviation {worst:.3g}"
            )
        if np.any(arrays["scales"] <= 0):
            raise ValueError("MixtureTable.scales: expected scales > 0")
        dtype = jnp.result_type(float)
        object.__setattr__(self, "weights", jnp.asarray(w / sums[..., None], dtype))
        object.__setattr__(self, "means", jnp.asarray(arrays["means"], dtype))
        object.__setattr__(self, "scales", jnp.asarray(arrays["scales"], dtype))

    # -- shape ---------------------------------------------------------------------------

    @property
    def n_stiffness(self) -> int:
        return self.weights.shape[0]

    @property
    def n_depth(self) -> int:
        """Number of depth cells (the no-nodule cell excluded)."""
        return self.weights.shape[1] - 1

    @property
    def n_components(self) -> int:
        return self.weights.shape[2]

    # -- densities -----------------------------------------------------------------------

    def component_log_prob(
        self, f: Float[Array, "*batch"]
    ) -> Float[Array, "*batch n_stiffness n_cell n_components"]:
        """log w_c + log p_c(F) for every component of every cell."""
        f = jnp.asarray(f, self.means.dtype)[..., None, None, None]
        lp = component_log_prob(self.family, f, self.means, self.scales)
        return jnp.log(self.weights) + lp

    def log_prob(self, f: Float[Array, "*batch"]) -> Float[Array, "*batch n_stiffness n_cell"]:
        """log p_K(F | cell) for every stiffness and cell (last cell: no nodule).

        Args:
            f: prominence(s) F (N), any batch shape.

        Returns:
            Log-densities, shape ``f.shape + (n_stiffness, n_depth + 1)``; ``-inf``
            outside the support, NaN for a NaN F (the belief update rejects both).
        """
        return logsumexp(self.component_log_prob(f), axis=-1)

    def log_prob_at(
        self, f: Float[Array, ""], stiffness_index: Int[Array, ""]
    ) -> Float[Array, " n_cell"]:
        """log p_K(F | cell) for one stiffness index, shape (n_depth + 1,)."""
        w = self.weights[stiffness_index]
        lp = component_log_prob(
            self.family, jnp.asarray(f, self.means.dtype), self.means[stiffness_index],
            self.scales[stiffness_index],
        )
        return logsumexp(jnp.log(w) + lp, axis=-1)

    def mean(self) -> Float[Array, "n_stiffness n_cell"]:
        """Per-cell mean E[F | K, cell] (N)."""
        m, _ = component_moments(self.family, self.means, self.scales)
        return jnp.sum(self.weights * m, axis=-1)

    def variance(self) -> Float[Array, "n_stiffness n_cell"]:
        """Per-cell variance Var[F | K, cell] (N^2), by the law of total variance."""
        m, v = component_moments(self.family, self.means, self.scales)
        mu = jnp.sum(self.weights * m, axis=-1, keepdims=True)
        return jnp.sum(self.weights * (v + (m - mu) ** 2), axis=-1)

    def sample(
        self, key: PRNGKeyArray, stiffness_index: Int[Array, ""], cell: Int[Array, ""]
    ) -> Float[Array, ""]:
        """One prominence F (N) drawn from p_K(F | cell).

        Args:
            key: PRNG key.
            stiffness_index: index into the stiffness levels.
            cell: depth index, or ``n_depth`` for no nodule.
        """
        k_comp, k_draw = jax.random.split(key)
        w = self.weights[stiffness_index, cell]
        c = jax.random.categorical(k_comp, jnp.log(w))
        loc = self.means[stiffness_index, cell, c]
        scale = self.scales[stiffness_index, cell, c]
        return component_sample(self.family, k_draw, loc, scale)

    def astype(self, dtype) -> MixtureTable:
        """The same table with its arrays cast to ``dtype`` (for float64 references)."""
        return MixtureTable(
            jnp.asarray(self.weights, dtype), jnp.asarray(self.means, dtype),
            jnp.asarray(self.scales, dtype), family=self.family,
        )


jax.tree_util.register_dataclass(
    MixtureTable, data_fields=["weights", "means", "scales"], meta_fields=["family"]
)
