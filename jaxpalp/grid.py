"""The discretisation the controller works on: depths D and stiffness levels K.

The paper (Table 2) uses D = [2 : 0.2 : 8] mm (31 depths) and the 15 calibrated
stiffness levels of the VLM probe, with K_detect = 0.68 Nm/rad for lateral sweeps.

A depth distribution P(d) on the grid spreads each depth's mass uniformly over its cell
(:func:`cell_edges`): its quantiles and central credible intervals (:func:`depth_quantile`,
:func:`credible_interval`) are the ones the session reports and every evaluation scores.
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


def cell_edges(depths_mm) -> np.ndarray:
    """(n_depth + 1,) edges (mm) of the grid depths' cells: each depth's mass spreads
    uniformly over its cell, from the midpoints to its neighbours (half a step past
    the ends)."""
    d = np.asarray(depths_mm, np.float64)
    mid = 0.5 * (d[1:] + d[:-1])
    return np.concatenate([[d[0] - (mid[0] - d[0])], mid, [d[-1] + (d[-1] - mid[-1])]])


def depth_quantile(p_depth, depths_mm, q) -> np.ndarray:
    """Quantiles (mm) of the piecewise-uniform depth distribution of P(d).

    Each grid depth's mass is spread uniformly over its cell (:func:`cell_edges`), so
    the cumulative distribution is continuous and piecewise linear between the edges.

    Args:
        p_depth: (n, n_depth) P(d) per episode (normalised here).
        depths_mm: the grid depths (mm).
        q: the probability level in [0, 1].

    Returns:
        (n,) the q-quantile of each episode's distribution (mm).
    """
    p = np.asarray(p_depth, np.float64)
    p = p / p.sum(axis=-1, keepdims=True)
    edges = cell_edges(depths_mm)
    cdf = np.cumsum(p, axis=-1)
    # the cell holding the quantile: the first whose cumulative mass reaches q
    i = np.minimum(np.sum(cdf < q, axis=-1), p.shape[-1] - 1)
    rows = np.arange(p.shape[0])
    below = cdf[rows, i] - p[rows, i]
    frac = np.clip((q - below) / np.maximum(p[rows, i], 1e-300), 0.0, 1.0)
    return edges[i] + frac * (edges[i + 1] - edges[i])


def credible_interval(p_depth, depths_mm, mass: float) -> tuple[np.ndarray, np.ndarray]:
    """The central ``mass`` credible interval (mm) of each episode's P(d): its
    (1 - mass) / 2 and (1 + mass) / 2 quantiles (:func:`depth_quantile`)."""
    return (depth_quantile(p_depth, depths_mm, 0.5 * (1.0 - mass)),
            depth_quantile(p_depth, depths_mm, 0.5 * (1.0 + mass)))
