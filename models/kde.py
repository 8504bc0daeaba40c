"""The paper's route, kept as the reference: one Gaussian KDE per cell, linear in depth.

The paper ("Likelihood functions" section, Fig. 13) fits a non-parametric kernel density
(Matlab ``fitdist(x, 'Kernel')``, Gaussian kernel) to the 25 prominences of each
(direction, stiffness, condition) and, to reach the 0.2 mm depth grid, interpolates the
densities linearly between the calibrated depths 2, 4, 6, 8 mm ("linear interpolation of
uncertain data")::

    p_K(F | d) = (1 - t) p_K(F | d_i) + t p_K(F | d_{i+1}),   t = (d - d_i) / (d_{i+1} - d_i)

A Gaussian KDE is itself a Gaussian mixture (one component per trial, standard deviation
h), so the interpolated density is a Gaussian mixture too, and :meth:`KDEModel.table` is
exact: the same interface (:func:`models.to_table`) serves the two routes.

Bandwidth rules (``bandwidth=``):

- ``"matlab"`` (default): Matlab ``ksdensity``'s rule, the paper's tool:
  h = sigma (4 / (3 n))^(1/5) with the robust sigma = MAD / 0.6745 (MAD: median absolute
  deviation from the median); the sample standard deviation if MAD = 0.
- ``"scott"``: h = s n^(-1/5) (scipy ``gaussian_kde`` default; s: sample sd, ddof 1).
- ``"silverman"``: h = s (3 n / 4)^(-1/5) (scipy ``bw_method="silverman"``).

The KDE has a density only at the calibrated stiffness levels (the paper interpolates in
depth only); asking for another K, or a depth outside the calibrated range, raises.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
from scipy.special import logsumexp

from jaxpalp import families
from jaxpalp.grid import DIRECTIONS, Grid
from jaxpalp.sensor import MixtureTable

from .calibration import STIFFNESS_ATOL, Calibration, condition_label

BANDWIDTH_RULES = ("matlab", "scott", "silverman")
#: The kernel: a Gaussian KDE is a mixture of this family (``jaxpalp.families``).
KERNEL_FAMILY = "normal"


def bandwidth(samples, rule: str = "matlab") -> float:
    """Kernel standard deviation h (N) of a 1-D sample by a named rule (module docstring)."""
    x = np.asarray(samples, np.float64)
    n = x.size
    if n < 2:
        raise ValueError(f"samples: expected at least 2 values for a bandwidth, got {n}")
    s = float(np.std(x, ddof=1))
    if rule == "matlab":
        mad = float(np.median(np.abs(x - np.median(x))))
        sigma = mad / 0.6745 if mad > 0 else s
        h = sigma * (4.0 / (3.0 * n)) ** 0.2
    elif rule == "scott":
        h = s * n ** (-0.2)
    elif rule == "silverman":
        h = s * (3.0 * n / 4.0) ** (-0.2)
    else:
        raise ValueError(f"bandwidth: expected one of {BANDWIDTH_RULES}, got {rule!r}")
    if not h > 0:
        raise ValueError(f"samples: all {n} prominences are equal; a KDE bandwidth is 0")
    return h


@dataclass(frozen=True)
class DirectionKDE:
    """The KDEs of one direction.

    Attributes:
        stiffnesses: calibrated stiffness levels (Nm/rad), shape (n_k,).
        depths_mm: calibrated depths (mm), shape (n_d,).
        samples: prominences (N) per cell, shape (n_k, n_d + 1, n_max), cell n_d = no
            nodule, padded with 0 where ``mask`` is False.
        mask: which entries of ``samples`` are data.
        bandwidths: kernel sd h (N) per cell, shape (n_k, n_d + 1).
    """

    stiffnesses: np.ndarray
    depths_mm: np.ndarray
    samples: np.ndarray
    mask: np.ndarray
    bandwidths: np.ndarray

    def stiffness_index(self, stiffness_nm_per_rad) -> np.ndarray:
        k = np.atleast_1d(np.asarray(stiffness_nm_per_rad, np.float64))
        i = np.argmin(np.abs(k[:, None] - self.stiffnesses[None, :]), axis=1)
        off = np.abs(self.stiffnesses[i] - k) > STIFFNESS_ATOL
        if np.any(off):
            raise ValueError(
                f"stiffness_nm_per_rad: the KDE route has densities only at the calibrated "
                f"levels {self.stiffnesses.tolist()} Nm/rad, got {k[off][0]}"
            )
        return i

    def interpolation(self, depth_mm) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Cells and weights of the linear interpolation in depth.

        Returns:
            (lower cell, upper cell, t), each shape (n,): p = (1-t) p_lower + t p_upper;
            NaN depths give the no-nodule cell with t = 0.
        """
        d = np.atleast_1d(np.asarray(depth_mm, np.float64))
        nod = np.isfinite(d)
        dd = self.depths_mm
        lo_d, hi_d = dd[0], dd[-1]
        if np.any(nod & ((d < lo_d - 1e-9) | (d > hi_d + 1e-9))):
            bad = d[nod & ((d < lo_d - 1e-9) | (d > hi_d + 1e-9))][0]
            raise ValueError(
                f"depth_mm: the KDE route interpolates within the calibrated depths "
                f"[{lo_d}, {hi_d}] mm, got {bad}"
            )
        dc = np.clip(np.where(nod, d, lo_d), lo_d, hi_d)
        if dd.size == 1:
            lower = np.zeros(d.shape, int)
            upper, t = lower, np.zeros(d.shape)
        else:
            lower = np.clip(np.searchsorted(dd, dc, side="right") - 1, 0, dd.size - 2)
            upper = lower + 1
            t = (dc - dd[lower]) / (dd[upper] - dd[lower])
        nn = dd.size
        lower = np.where(nod, lower, nn)
        upper = np.where(nod, upper, nn)
        t = np.where(nod, np.clip(t, 0.0, 1.0), 0.0)
        return lower, upper, t

    def cell_log_prob(self, f, k_index, cell) -> np.ndarray:
        """log KDE density of each cell (no interpolation) at F, shape (n,)."""
        f = np.atleast_1d(np.asarray(f, np.float64))
        x = self.samples[k_index, cell]  # (n, n_max)
        m = self.mask[k_index, cell]
        h = self.bandwidths[k_index, cell][:, None]
        with jax.enable_x64(True):  # the reference route stays float64
            lp = np.asarray(families.get(KERNEL_FAMILY).log_prob(
                jnp.asarray(f[:, None]), jnp.asarray(x), jnp.asarray(h)))
        lp = np.where(m, lp, -np.inf)
        return logsumexp(lp, axis=1) - np.log(m.sum(axis=1))

    def log_prob(self, f, depth_mm, stiffness_nm_per_rad) -> np.ndarray:
        """log p_K(F | d), linearly interpolated in depth, shape (n,)."""
        f = np.atleast_1d(np.asarray(f, np.float64))
        ki = self.stiffness_index(stiffness_nm_per_rad)
        ki, f = np.broadcast_arrays(ki, f)
        lower, upper, t = self.interpolation(depth_mm)
        lower, upper, t, f = np.broadcast_arrays(lower, upper, t, f)
        a = self.cell_log_prob(f, ki, lower)
        b = self.cell_log_prob(f, ki, upper)
        with np.errstate(divide="ignore"):
            return np.logaddexp(np.log1p(-t) + a, np.log(t) + b)

    def table(self, grid: Grid) -> MixtureTable:
        """The interpolated KDEs on ``grid`` as an exact normal ``MixtureTable``.

        Components: 2 n_max per cell (the trials of the lower and upper calibrated depth),
        weights (1 - t) / n_lower and t / n_upper; padding has weight 0.
        """
        ki = self.stiffness_index(grid.stiffnesses)
        lower, upper, t = self.interpolation(grid.depths)
        nn = self.depths_mm.size
        lower = np.append(lower, nn)
        upper = np.append(upper, nn)
        t = np.append(t, 0.0)
        parts = []
        for cell, wt in ((lower, 1.0 - t), (upper, t)):
            x = self.samples[ki[:, None], cell[None, :]]  # (n_k, n_cell, n_max)
            m = self.mask[ki[:, None], cell[None, :]]
            n = m.sum(axis=-1, keepdims=True)
            w = np.where(m, wt[None, :, None] / n, 0.0)
            h = np.broadcast_to(self.bandwidths[ki[:, None], cell[None, :]][..., None], x.shape)
            parts.append((w, np.where(m, x, 0.0), np.where(m, h, 1.0)))
        w, mu, s = (np.concatenate(p, axis=-1) for p in zip(*parts, strict=True))
        return MixtureTable(w, mu, s, family=KERNEL_FAMILY)


@dataclass(frozen=True)
class KDEModel:
    """The paper's KDE route for both directions (see the module docstring).

    Build with :func:`fit_kde`.
    """

    kdes: dict[str, DirectionKDE]
    rule: str = "matlab"

    def fit(self, direction: str) -> DirectionKDE:
        if direction not in self.kdes:
            raise ValueError(
                f"direction: expected one of {tuple(self.kdes)} (fitted), got {direction!r}"
            )
        return self.kdes[direction]

    def log_prob(self, direction: str, f, depth_mm, stiffness_nm_per_rad) -> np.ndarray:
        """log p_K(F | d) (d NaN: no nodule), shape (n,)."""
        return self.fit(direction).log_prob(f, depth_mm, stiffness_nm_per_rad)

    predictive_log_prob = log_prob  # no parameter uncertainty to integrate


def fit_kde(calibration: Calibration, rule: str = "matlab") -> KDEModel:
    """One Gaussian KDE per (direction, stiffness, condition) of a calibration.

    Every direction present must have, at every stiffness level, every calibrated depth
    and the no-nodule condition (the paper's full factorial design).

    Raises:
        ValueError: naming the missing cell, or an unknown bandwidth rule.
    """
    if rule not in BANDWIDTH_RULES:
        raise ValueError(f"rule: expected one of {BANDWIDTH_RULES}, got {rule!r}")
    kdes = {}
    for direction in DIRECTIONS:
        sub = calibration.where_direction(direction)
        if len(sub) == 0:
            continue
        ks, ds = sub.stiffnesses(), sub.depths()
        if ds.size == 0:
            raise ValueError(f"depth_mm: {direction} has no rows with a nodule")
        cells = {(k, d): x for k, d, x in sub.cells(direction)}
        n_max = max(x.size for x in cells.values())
        shape = (ks.size, ds.size + 1)
        samples = np.zeros((*shape, n_max))
        mask = np.zeros((*shape, n_max), bool)
        bw = np.ones(shape)
        for i, k in enumerate(ks):
            for j, d in enumerate([*ds, np.nan]):
                key = next(
                    (c for c in cells if c[0] == k and np.array_equal(c[1], d, equal_nan=True)),
                    None,
                )
                if key is None:
                    raise ValueError(
                        f"calibration: the KDE route needs every cell; {direction} "
                        f"K={k:g} Nm/rad {condition_label(d)} has no trials"
                    )
                x = cells[key]
                samples[i, j, : x.size] = x
                mask[i, j, : x.size] = True
                bw[i, j] = bandwidth(x, rule)
        kdes[direction] = DirectionKDE(ks, ds, samples, mask, bw)
    if not kdes:
        raise ValueError("calibration: no rows")
    return KDEModel(kdes, rule)
