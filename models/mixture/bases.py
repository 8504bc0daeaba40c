"""The bases of the smooth mixture: Legendre polynomials in the scaled depth u and
stiffness v, evaluated once per distinct (depth, stiffness) cell of a set of points."""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from .spec import MixtureSpec


class Design(NamedTuple):
    """Basis functions at the m distinct (depth, stiffness) cells of n points.

    Calibration rows repeat a few cells (4 depths + none x 15 stiffnesses), so the
    mixture parameters are computed once per cell and gathered to the rows by ``cell``.

    Attributes:
        cell: the cell of each point, shape (n,), values in [0, m).
        nodule: True where the cell has a nodule, shape (m,).
        basis: tensor Legendre basis B(d, K), shape (m, n_basis); zero rows for no nodule.
        weight_basis: the shape basis W = [P_0(u) .. P_S(u), v], shape (m, S + 2).
        nn_basis: Legendre basis in K, shape (m, stiffness_degree + 1).
        nn_weight_basis: [1, v], shape (m, 2).
        scaling: (center, spread, nn_center, nn_spread) of the spec, shape (4,). Carried
            as data rather than as compile-time constants, so that both directions (and
            any refit) share one compiled program.
        zero_bin: the spec's ``zero_bin_n`` (N), shape (); data for the same reason.
    """

    cell: Int[Array, " n"]
    nodule: Bool[Array, " m"]
    basis: Float[Array, "m n_basis"]
    weight_basis: Float[Array, "m n_shape"]
    nn_basis: Float[Array, "m n_kbasis"]
    nn_weight_basis: Float[Array, "m 2"]
    scaling: Float[Array, "4"]
    zero_bin: Float[Array, ""]


def _scaled(x: np.ndarray, lo: float, hi: float) -> np.ndarray:
    return 2.0 * (x - lo) / (hi - lo) - 1.0


def design(depth_mm, stiffness_nm_per_rad, spec: MixtureSpec) -> Design:
    """Evaluate the bases at points (numpy, outside jit: the points are data).

    Args:
        depth_mm: depths d (mm), NaN for no nodule, shape (n,).
        stiffness_nm_per_rad: stiffnesses K (Nm/rad), shape (n,).
        spec: the mixture's spec (degrees and ranges).

    Returns:
        The :class:`Design` (float64 numpy arrays; cast by the caller).
    """
    d = np.atleast_1d(np.asarray(depth_mm, np.float64))
    k = np.atleast_1d(np.asarray(stiffness_nm_per_rad, np.float64))
    d, k = np.broadcast_arrays(d, k)
    if d.ndim != 1:
        raise ValueError(f"depth_mm: expected a 1-D array, got shape {d.shape}")
    key = np.stack([np.where(np.isfinite(d), d, -1.0), k], axis=1)
    cells, cell = np.unique(key, axis=0, return_inverse=True)
    d = np.where(cells[:, 0] < 0, np.nan, cells[:, 0])
    k = cells[:, 1]
    nodule = np.isfinite(d)
    u = np.where(nodule, _scaled(np.where(nodule, d, 0.0), *spec.depth_range_mm), 0.0)
    v = _scaled(k, *spec.stiffness_range_nm_per_rad)
    pu = np.polynomial.legendre.legvander(u, spec.depth_degree)
    pv = np.polynomial.legendre.legvander(v, spec.stiffness_degree)
    basis = (pu[:, :, None] * pv[:, None, :]).reshape(d.shape[0], -1)
    basis = np.where(nodule[:, None], basis, 0.0)
    ones = np.ones_like(u)
    pw = np.polynomial.legendre.legvander(u, spec.shape_depth_degree)
    return Design(
        cell=cell.reshape(-1),
        nodule=nodule,
        basis=basis,
        weight_basis=np.concatenate([pw, v[:, None]], axis=-1),
        nn_basis=pv,
        nn_weight_basis=np.stack([ones, v], axis=-1),
        scaling=np.array([spec.center, spec.spread, spec.nn_center, spec.nn_spread]),
        zero_bin=np.asarray(spec.zero_bin_n, np.float64),
    )


def _jnp_design(depth_mm, stiffness_nm_per_rad, spec: MixtureSpec) -> Design:
    """:func:`design` with its arrays as jnp arrays (default float dtype)."""
    return Design(*(jnp.asarray(a) for a in design(depth_mm, stiffness_nm_per_rad, spec)))
