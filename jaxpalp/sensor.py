"""The sensor model the controller uses: a table of finite mixtures p_K(F | cell).

One ``MixtureTable`` holds, for one sweep direction, the density of the force peak
prominence F (N) for every stiffness level K and every cell: the ``n_depth`` depths of
the grid and, last, "no nodule". Each density is a finite mixture of one component
family (the static field ``family``, one of :data:`FAMILIES`): ``"normal"``,
``"lognormal"`` (log F normal, F > 0) or ``"truncnormal"`` (normal truncated to F >= 0).
The families' densities, moments, draws and quadrature points are defined once, in
:mod:`jaxpalp.families`, and the fit's NumPyro distributions use the same functions.

Everything here is pure JAX and runs inside jit / vmap. The information-gain policy
integrates on each family's ``quadrature_points`` (:func:`jaxpalp.policy.eig_nodes`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import logsumexp
from jaxtyping import Array, Float, Int, PRNGKeyArray

from . import families
from .families import FAMILIES

__all__ = ["FAMILIES", "MixtureTable"]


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
        families.check(self.family, "MixtureTable.family")  # static: checked even when traced
        leaves = (self.weights, self.means, self.scales)
        if not all(_is_concrete(x) for x in leaves):
            return  # inside a transformation: validated when built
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

    @property
    def component_family(self) -> families.Family:
        """The component family's functions (:func:`jaxpalp.families.get`)."""
        return families.get(self.family, "MixtureTable.family")

    def component_log_prob(
        self, f: Float[Array, "*batch"]
    ) -> Float[Array, "*batch n_stiffness n_cell n_components"]:
        """log w_c + log p_c(F) for every component of every cell."""
        f = jnp.asarray(f, self.means.dtype)[..., None, None, None]
        lp = self.component_family.log_prob(f, self.means, self.scales)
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
        lp = self.component_family.log_prob(
            jnp.asarray(f, self.means.dtype), self.means[stiffness_index],
            self.scales[stiffness_index],
        )
        return logsumexp(jnp.log(w) + lp, axis=-1)

    def mean(self) -> Float[Array, "n_stiffness n_cell"]:
        """Per-cell mean E[F | K, cell] (N)."""
        m, _ = self.component_family.moments(self.means, self.scales)
        return jnp.sum(self.weights * m, axis=-1)

    def variance(self) -> Float[Array, "n_stiffness n_cell"]:
        """Per-cell variance Var[F | K, cell] (N^2), by the law of total variance."""
        m, v = self.component_family.moments(self.means, self.scales)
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
        return self.component_family.sample(k_draw, loc, scale)

    def astype(self, dtype) -> MixtureTable:
        """The same table with its arrays cast to ``dtype`` (for float64 references)."""
        return MixtureTable(
            jnp.asarray(self.weights, dtype), jnp.asarray(self.means, dtype),
            jnp.asarray(self.scales, dtype), family=self.family,
        )


jax.tree_util.register_dataclass(
    MixtureTable, data_fields=["weights", "means", "scales"], meta_fields=["family"]
)
