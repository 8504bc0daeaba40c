"""The discretisation the controller works on: depths D and stiffness levels K.

The paper (Table 2) uses D = [2 : 0.2 : 8] mm (31 depths) and the 15 calibrated
stiffness levels of the VLM probe, with K_detect = 0.68 Nm/rad for lateral sweeps.

A depth distribution P(d) on the grid is the belief's density at the grid depths, read
between them as a continuous density over the depths' cells (:func:`cell_edges`,
:func:`depth_quantiles`): its quantiles and central credible intervals
(:func:`credible_interval`) are the ones the session reports and every evaluation scores.
"""

from __future__ import annotations

import numpy as np

#: The 15 calibrated stiffness levels of the VLM probe (Nm/rad), paper Table 2.
PAPER_STIFFNESSES: tuple[float, ...] = (
    0.65, 0.66, 0.67, 0.68, 0.69, 0.70, 0.71, 0.73, 0.74, 0.76, 0.77, 0.80, 0.83, 0.87, 0.94,
)
#: K_detect (Nm/rad): the stiffness maximising the lateral SED (Eq. 1, Fig. 12A).
PAPER_K_DETECT: float = 0.68
#: The range of stiffness the VLM probe reaches with its 1.5 mm carbon rod (Nm/rad).
PROBE_STIFFNESS_RANGE: tuple[float, float] = (0.65, 0.94)
#: The two sweep kinds, in the order of the controller's direction codes (0, 1).
DIRECTIONS: tuple[str, str] = ("lateral", "longitudinal")
#: Where a longitudinal sweep finds its 0 mm indentation, as a fraction of its length along
#: it: at its start (the paper's) or at its middle, over the nodule estimate (the line is
#: centred on it); each has its shipped model and site effect (``models.SHIPPED``).
ZERO_POINTS: dict[str, float] = {"start": 0.0, "nodule": 0.5}
#: The 0 mm indentation is found again when a sweep's zero point lies farther than this
#: from the last detection (mm): "each time the region of exploration is changed" (paper).
ZERO_REDETECT_MM: float = 1.0


def check_direction(direction, name: str = "direction") -> str:
    """Return ``direction`` if it is one of :data:`DIRECTIONS`, else raise naming ``name``."""
    if not isinstance(direction, str) or direction not in DIRECTIONS:
        raise ValueError(f"{name}: expected one of {DIRECTIONS}, got {direction!r}")
    return direction


def _as_sorted_finite(name: str, values) -> tuple[float, ...]:
    arr = np.asarray(values, dtype=np.float64)
    if arr.ndim != 1 or arr.size == 0:
        raise ValueError(f"Grid.{name}: expected a non-empty 1-D sequence, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"Grid.{name}: expected finite values, got {arr.tolist()}")
    if np.any(np.diff(arr) <= 0):
        raise ValueError(f"Grid.{name}: expected strictly increasing values, got {arr.tolist()}")
    return tuple(float(v) for v in arr)


class Grid:
    """Depth grid (mm) and stiffness levels (Nm/rad) of one palpation problem.

    Immutable and hashable (it keeps its values as tuples), so a jitted controller can
    hold it as static metadata. ``depths`` and ``stiffnesses`` are read-only numpy arrays.

    Args:
        depths: strictly increasing nodule depths (mm), shape (n_depth,).
        stiffnesses: strictly increasing stiffness levels (Nm/rad), shape (n_stiffness,).
        k_detect: the lateral-sweep stiffness (Nm/rad); must be one of ``stiffnesses``.
        stiffness_range: allowed (min, max) stiffness (Nm/rad); defaults to the VLM
            probe's 0.65–0.94. Widen it explicitly for another probe.

    Raises:
        ValueError: naming the field, if a sequence is empty, not finite, not sorted,
            out of the stiffness range, or ``k_detect`` is not a level of the grid.
    """

    __slots__ = ("_depths", "_stiffnesses", "k_detect", "stiffness_range")

    def __init__(
        self,
        depths,
        stiffnesses,
        k_detect: float = PAPER_K_DETECT,
        stiffness_range: tuple[float, float] = PROBE_STIFFNESS_RANGE,
    ):
        d = _as_sorted_finite("depths", depths)
        s = _as_sorted_finite("stiffnesses", stiffnesses)
        lo, hi = (float(v) for v in stiffness_range)
        if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
            raise ValueError(
                f"Grid.stiffness_range: expected finite (min, max) with min < max, "
                f"got {stiffness_range}"
            )
        tol = 1e-9
        if s[0] < lo - tol or s[-1] > hi + tol:
            raise ValueError(
                f"Grid.stiffnesses: expected values in the probe's range [{lo}, {hi}] Nm/rad, "
                f"got {s[0]}..{s[-1]}; pass stiffness_range=(min, max) to widen it"
            )
        if d[0] < 0:
            raise ValueError(f"Grid.depths: expected depths >= 0 mm, got {d[0]}")
        k = float(k_detect)
        if not any(abs(v - k) < 1e-9 for v in s):
            raise ValueError(
                f"Grid.k_detect: expected one of the stiffness levels {list(s)}, got {k}"
            )
        object.__setattr__(self, "_depths", d)
        object.__setattr__(self, "_stiffnesses", s)
        object.__setattr__(self, "k_detect", k)
        object.__setattr__(self, "stiffness_range", (lo, hi))

    def __setattr__(self, name, value):
        raise AttributeError("Grid is immutable")

    def __eq__(self, other) -> bool:
        return isinstance(other, Grid) and self._key() == other._key()

    def __hash__(self) -> int:
        return hash(self._key())

    def _key(self):
        return (self._depths, self._stiffnesses, self.k_detect, self.stiffness_range)

    def __repr__(self) -> str:
        return (
            f"Grid(depths={self._depths[0]}..{self._depths[-1]} mm x {len(self._depths)}, "
            f"stiffnesses={list(self._stiffnesses)} Nm/rad, k_detect={self.k_detect})"
        )

    @property
    def depths(self) -> np.ndarray:
        """Depths (mm), shape (n_depth,), read-only."""
        a = np.asarray(self._depths)
        a.flags.writeable = False
        return a

    @property
    def stiffnesses(self) -> np.ndarray:
        """Stiffness levels (Nm/rad), shape (n_stiffness,), read-only."""
        a = np.asarray(self._stiffnesses)
        a.flags.writeable = False
        return a

    @classmethod
    def paper(cls) -> Grid:
        """The paper's grid: D = [2 : 0.2 : 8] mm, the 15 VLM levels, K_detect = 0.68."""
        depths = np.round(np.linspace(2.0, 8.0, 31), 10)
        return cls(depths=depths, stiffnesses=PAPER_STIFFNESSES, k_detect=PAPER_K_DETECT)

    @property
    def n_depth(self) -> int:
        return len(self._depths)

    @property
    def n_stiffness(self) -> int:
        return len(self._stiffnesses)

    @property
    def k_detect_index(self) -> int:
        """Index of ``k_detect`` in ``stiffnesses``."""
        return int(np.argmin(np.abs(np.asarray(self.stiffnesses) - self.k_detect)))

    def stiffness_index(self, stiffness: float) -> int:
        """Index of a stiffness level (Nm/rad); raises if it is not a level of the grid."""
        s = np.asarray(self.stiffnesses)
        i = int(np.argmin(np.abs(s - stiffness)))
        if abs(s[i] - stiffness) > 1e-6:
            raise ValueError(
                "stiffness: expected one of the grid's levels "
                f"{', '.join(f'{float(k):g}' for k in s)} Nm/rad, got {float(stiffness):g}"
            )
        return i

    def depth_index(self, depth_mm: float, *, exact: bool = False) -> int:
        """Index of the grid depth nearest ``depth_mm`` (mm).

        Args:
            depth_mm: a finite depth (mm).
            exact: if True, raise unless ``depth_mm`` is a grid depth (within 1e-9 mm).

        Raises:
            ValueError: naming ``depth_mm``, if it is not finite or (``exact``) not on the grid.
        """
        d = float(depth_mm)
        if not np.isfinite(d):
            raise ValueError(f"depth_mm: expected a finite depth (mm), got {depth_mm}")
        i = int(np.argmin(np.abs(np.asarray(self._depths) - d)))
        if exact and abs(self._depths[i] - d) > 1e-9:
            raise ValueError(
                f"depth_mm: expected one of the grid's depths "
                f"{self._depths[0]}..{self._depths[-1]} mm, got {d}"
            )
        return i

    def check_stiffness(self, stiffness: float, name: str = "stiffness") -> float:
        """Check that a stiffness (Nm/rad) is finite and in the probe's range."""
        lo, hi = self.stiffness_range
        k = float(stiffness)
        if not np.isfinite(k) or k < lo - 1e-9 or k > hi + 1e-9:
            raise ValueError(f"{name}: expected a stiffness in [{lo}, {hi}] Nm/rad, got {k}")
        return k


# -- credible intervals of a depth distribution on the grid (host-side numpy) --------------

#: Integration points per cell of the depth density between the grid depths.
_POINTS_PER_CELL = 32
#: P(d) is read as a smooth density where the grid resolves it: where the neighbours of
#: its most probable depth lie within this many nats of it (a belief wider than a cell).
_RESOLVED_NATS = 20.0
#: A depth with no mass (P(d) = 0, underflow) continues its nearest depth with mass at this
#: slope (nats per grid step), so that the interpolant meets no cliff.
_EMPTY_SLOPE_NATS = 100.0
#: Rows interpolated at once (bounds the memory of the integration grid).
_CHUNK = 1024


def cell_edges(depths_mm) -> np.ndarray:
    """(n_depth + 1,) edges (mm) of the grid depths' cells: from the midpoints to their
    neighbours, half a step past the ends (the support of a depth distribution)."""
    d = np.asarray(depths_mm, np.float64)
    mid = 0.5 * (d[1:] + d[:-1])
    return np.concatenate([[d[0] - (mid[0] - d[0])], mid, [d[-1] + (d[-1] - mid[-1])]])


def _check_p_depth(p_depth, depths_mm) -> tuple[np.ndarray, np.ndarray]:
    p = np.asarray(p_depth, np.float64)
    d = np.asarray(depths_mm, np.float64)
    if p.ndim != 2 or d.ndim != 1 or p.shape[-1] != d.size or d.size < 2:
        raise ValueError(f"p_depth: expected (n, n_depth) with n_depth = {d.size} >= 2 grid "
                         f"depths, got shape {p.shape}")
    if not np.all(np.diff(d) > 0):
        raise ValueError("depths_mm: expected strictly increasing depths")
    bad = ~np.all(np.isfinite(p), axis=-1) | np.any(p < 0, axis=-1) | ~(p.sum(-1) > 0)
    if np.any(bad):
        rows = np.flatnonzero(bad)
        raise ValueError(f"p_depth: row(s) {rows[:5].tolist()} are not a distribution "
                         "(a non-finite or negative entry, or no mass)")
    return p / p.sum(axis=-1, keepdims=True), d


def _uniform_quantile(p, d, q) -> np.ndarray:
    """The q-quantile with each depth's mass uniform over its cell (a belief sharper
    than a cell: nothing locates its mass within the cell)."""
    edges = cell_edges(d)
    cdf = np.cumsum(p, axis=-1)
    i = np.minimum(np.sum(cdf < q, axis=-1), p.shape[-1] - 1)
    rows = np.arange(p.shape[0])
    below = cdf[rows, i] - p[rows, i]
    frac = np.clip((q - below) / np.maximum(p[rows, i], 1e-300), 0.0, 1.0)
    return edges[i] + frac * (edges[i + 1] - edges[i])


def _filled_log(p) -> np.ndarray:
    """log P(d), each empty depth continued from its nearest depth with mass
    (``_EMPTY_SLOPE_NATS`` per step) so that the interpolant stays finite and smooth."""
    with np.errstate(divide="ignore"):
        lp = np.log(p)
    n = lp.shape[-1]
    idx = np.arange(n)
    has = p > 0
    left = np.maximum.accumulate(np.where(has, idx, -1), axis=-1)
    right = np.minimum.accumulate(np.where(has, idx, n)[:, ::-1], axis=-1)[:, ::-1]
    rows = np.arange(p.shape[0])[:, None]
    from_left = np.where(left >= 0, lp[rows, np.clip(left, 0, n - 1)]
                         - _EMPTY_SLOPE_NATS * (idx - left), -np.inf)
    from_right = np.where(right < n, lp[rows, np.clip(right, 0, n - 1)]
                          - _EMPTY_SLOPE_NATS * (right - idx), -np.inf)
    return np.where(has, lp, np.maximum(from_left, from_right))


def _smooth_quantiles(lp, d, qs) -> np.ndarray:
    """(n, len(qs)) quantiles of the density whose log is the modified Akima interpolant
    of ``lp`` through the grid depths (held flat over the half cells past the ends),
    integrated by the trapezoid rule on ``_POINTS_PER_CELL`` points per cell."""
    from scipy.integrate import cumulative_trapezoid
    from scipy.interpolate import Akima1DInterpolator

    edges = cell_edges(d)
    x = np.unique(np.concatenate([np.linspace(edges[i], edges[i + 1], _POINTS_PER_CELL + 1)
                                  for i in range(d.size)]))
    log_f = Akima1DInterpolator(d, lp.T, axis=0, method="makima")(np.clip(x, d[0], d[-1]))
    f = np.exp(log_f - log_f.max(axis=0))
    cdf = cumulative_trapezoid(f, x, axis=0, initial=0.0)
    cdf /= cdf[-1]
    # the first integration point whose cumulative mass reaches each q, then linear
    # interpolation within its step
    out = np.empty((lp.shape[0], len(qs)))
    for j, q in enumerate(qs):
        k = np.clip(np.sum(cdf < q, axis=0), 1, x.size - 1)
        cols = np.arange(lp.shape[0])
        c0, c1 = cdf[k - 1, cols], cdf[k, cols]
        frac = np.clip((q - c0) / np.maximum(c1 - c0, 1e-300), 0.0, 1.0)
        out[:, j] = x[k - 1] + frac * (x[k] - x[k - 1])
    return out


def depth_quantiles(p_depth, depths_mm, qs) -> np.ndarray:
    """Quantiles (mm) of each episode's depth distribution, read as a continuous density.

    P(d) holds the belief at the grid depths: the posterior density sampled there. Where
    the grid resolves it (the neighbours of its most probable depth within
    ``_RESOLVED_NATS`` of it: the belief is wider than a cell), its log is interpolated
    between the depths by the modified Akima interpolant (local, no overshoot next to an
    empty depth), held flat over the half cells past the ends (:func:`cell_edges`), and
    integrated; a Gaussian belief sampled on the grid gets back its own quantiles, where
    spreading each depth's mass uniformly over its cell would widen the central interval
    by up to a cell. A belief sharper than a cell keeps each depth's mass uniform over its
    cell (the grid cannot say where in the cell it lies).

    Args:
        p_depth: (n, n_depth) P(d) per episode (normalised here; non-negative, finite,
            with mass).
        depths_mm: the grid depths (mm), strictly increasing.
        qs: probability levels in [0, 1].

    Returns:
        (n, len(qs)) the quantiles of each episode's distribution (mm).

    Raises:
        ValueError: a shape that does not match the depths, a level outside [0, 1], or a
            row that is not a distribution.
    """
    p, d = _check_p_depth(p_depth, depths_mm)
    qs = np.atleast_1d(np.asarray(qs, np.float64))
    if qs.ndim != 1 or not np.all((qs >= 0) & (qs <= 1)):
        raise ValueError(f"qs: expected probability levels in [0, 1], got {qs.tolist()}")
    lp = _filled_log(p)
    top = np.argmax(lp, axis=-1)
    rows = np.arange(p.shape[0])
    nb_lo = lp[rows, np.maximum(top - 1, 0)]
    nb_hi = lp[rows, np.minimum(top + 1, d.size - 1)]
    resolved = np.minimum(nb_lo, nb_hi) >= lp[rows, top] - _RESOLVED_NATS
    out = np.empty((p.shape[0], qs.size))
    sharp = ~resolved
    out[sharp] = np.stack([_uniform_quantile(p[sharp], d, q) for q in qs], axis=-1)
    smooth = np.flatnonzero(resolved)
    for start in range(0, smooth.size, _CHUNK):
        r = smooth[start:start + _CHUNK]
        out[r] = _smooth_quantiles(lp[r], d, qs)
    return out


def depth_quantile(p_depth, depths_mm, q) -> np.ndarray:
    """(n,) the q-quantile (mm) of each episode's P(d) (:func:`depth_quantiles`)."""
    return depth_quantiles(p_depth, depths_mm, [q])[:, 0]


def credible_interval(p_depth, depths_mm, mass: float) -> tuple[np.ndarray, np.ndarray]:
    """The central ``mass`` credible interval (mm) of each episode's P(d): its
    (1 - mass) / 2 and (1 + mass) / 2 quantiles (:func:`depth_quantiles`)."""
    if not 0.0 < float(mass) < 1.0:
        raise ValueError(f"mass: expected a probability in (0, 1), got {mass}")
    q = depth_quantiles(p_depth, depths_mm, [0.5 * (1.0 - mass), 0.5 * (1.0 + mass)])
    return q[:, 0], q[:, 1]
