"""The long-form calibration data every likelihood model is fitted on.

One row per sweep: its direction, the probe stiffness K (Nm/rad), the nodule depth d (mm;
NaN for a sweep over tissue without a nodule) and the force peak prominence F (N). Both
inputs of :mod:`fitting.data` (the simulator's campaign Dataset and the tidy CSV
``direction,stiffness_nm_per_rad,depth_mm,prominence_n``) convert to this one type, and
:func:`validate` is the one place where bad rows are refused and thin cells excluded.

It lives in ``models`` (not ``fitting``) because the KDE reference of :mod:`models.kde`
consumes it and ``models`` must not import ``fitting``.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np

from jaxpalp.grid import DIRECTIONS, PROBE_STIFFNESS_RANGE

#: A (direction, stiffness, condition) cell with fewer trials than this is excluded.
MIN_TRIALS_PER_CELL = 3
#: Stiffness levels closer than this (Nm/rad) are the same level.
STIFFNESS_ATOL = 1e-6


def condition_label(depth_mm: float) -> str:
    """The condition name of a depth (mm): ``"d4"`` for 4 mm, ``"d4.5"``, ``"none"`` for NaN."""
    if not np.isfinite(depth_mm):
        return "none"
    return f"d{float(depth_mm):g}"


@dataclass(frozen=True)
class Calibration:
    """Calibration sweeps in long form (one row per sweep), validated.

    Args:
        direction: sweep direction of each row, "lateral" or "longitudinal", shape (n,).
        stiffness_nm_per_rad: probe stiffness K (Nm/rad), shape (n,).
        depth_mm: nodule depth d (mm), NaN for "no nodule", shape (n,).
        prominence_n: force peak prominence F (N), >= 0, shape (n,).
        source: where the rows came from (a path or "campaign" / "synthetic").
        synthetic: whether the rows are simulated rather than measured.
        tissue: tissue / phantom name, if known.
        exclusions: human-readable notes on rows dropped by :func:`validate`.
        site: the sweep line of each row, shape (n,) int, or None where unknown: rows of
            one direction and condition with the same id were swept along the same line
            (at any stiffness: a ``sites:S,R`` campaign's repeats), so they share the
            site's error (:mod:`models.site`); -1: the row's own line.
        width_mm: the peak width W (mm) of each row's sweep, shape (n,) float, NaN where
            not measured, or None (:mod:`models.width`).

    Build it with :func:`validate`, which checks every field; the constructor does not.
    """

    direction: np.ndarray
    stiffness_nm_per_rad: np.ndarray
    depth_mm: np.ndarray
    prominence_n: np.ndarray
    source: str = ""
    synthetic: bool = False
    tissue: str = ""
    exclusions: tuple[str, ...] = field(default=())
    site: np.ndarray | None = None
    width_mm: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.prominence_n.shape[0])

    @property
    def nodule(self) -> np.ndarray:
        """True where the sweep went over a nodule, shape (n,)."""
        return np.isfinite(self.depth_mm)

    def select(self, mask: np.ndarray) -> Calibration:
        """The rows where ``mask`` is true (metadata kept)."""
        mask = np.asarray(mask, bool)
        return Calibration(
            self.direction[mask], self.stiffness_nm_per_rad[mask], self.depth_mm[mask],
            self.prominence_n[mask], self.source, self.synthetic, self.tissue, self.exclusions,
            None if self.site is None else self.site[mask],
            None if self.width_mm is None else self.width_mm[mask],
        )

    def site_groups(self) -> np.ndarray:
        """One group index per row, shape (n,) int in [0, n_groups): rows swept along one
        line (same direction, condition and :attr:`site` id >= 0) share a group; every
        other row is a group of its own. Groups are numbered in order of first row."""
        n = len(self)
        if self.site is None:
            return np.arange(n)
        keys = [(str(a), condition_label(b), int(s)) if s >= 0 else ("", "", -1 - i)
                for i, (a, b, s) in enumerate(zip(self.direction, self.depth_mm, self.site,
                                                  strict=True))]
        index: dict = {}
        return np.asarray([index.setdefault(k, len(index)) for k in keys], np.int64)

    def where_direction(self, direction: str) -> Calibration:
        """The rows of one direction."""
        _check_direction(direction)
        return self.select(self.direction == direction)

    def depths(self) -> np.ndarray:
        """Distinct nodule depths (mm), sorted."""
        d = self.depth_mm[self.nodule]
        return np.unique(d)

    def stiffnesses(self) -> np.ndarray:
        """Distinct stiffness levels (Nm/rad), sorted."""
        return np.unique(self.stiffness_nm_per_rad)

    def cells(self, direction: str):
        """Yield ``(stiffness, depth_mm, prominences)`` per cell of one direction.

        ``depth_mm`` is NaN for the no-nodule cell; cells are ordered by stiffness, then
        depth with "no nodule" last.
        """
        sub = self.where_direction(direction)
        for k in sub.stiffnesses():
            at_k = sub.stiffness_nm_per_rad == k
            for d in [*sub.depths(), np.nan]:
                in_cell = at_k & (np.isnan(sub.depth_mm) if np.isnan(d) else sub.depth_mm == d)
                if np.any(in_cell):
                    yield float(k), float(d), sub.prominence_n[in_cell]


def _check_direction(direction: str) -> None:
    if direction not in DIRECTIONS:
        raise ValueError(f"direction: expected one of {DIRECTIONS}, got {direction!r}")


def validate(
    direction,
    stiffness_nm_per_rad,
    depth_mm,
    prominence_n,
    *,
    source: str = "",
    synthetic: bool = False,
    tissue: str = "",
    stiffness_range: tuple[float, float] = PROBE_STIFFNESS_RANGE,
    min_trials: int = MIN_TRIALS_PER_CELL,
    exclusions: tuple[str, ...] = (),
    site=None,
    width_mm=None,
) -> Calibration:
    """Check calibration rows and build a :class:`Calibration`.

    Refused (``ValueError`` naming the field, the offending row and the expected value):
    an unknown direction, a non-finite or out-of-range stiffness, a negative depth, a NaN,
    infinite or negative prominence, arrays of different lengths, no rows at all.

    Excluded and reported (a ``UserWarning`` and a note in ``Calibration.exclusions``):
    every (direction, stiffness, condition) cell with fewer than ``min_trials`` rows; a
    density cannot be estimated from one or two sweeps (a KDE bandwidth is undefined).

    Args:
        direction: "lateral" / "longitudinal" per row, shape (n,).
        stiffness_nm_per_rad: K (Nm/rad) per row, shape (n,).
        depth_mm: depth (mm) per row, NaN for no nodule, shape (n,).
        prominence_n: F (N) per row, shape (n,).
        source, synthetic, tissue: provenance, copied into the result.
        stiffness_range: allowed (min, max) K (Nm/rad); the VLM probe's by default.
        min_trials: fewest rows a cell must have to be kept.
        exclusions: notes already made upstream (e.g. invalid simulated trials).
        site: the sweep line id of each row (integers >= -1, shape (n,);
            :class:`Calibration`), or None.
        width_mm: the peak width (mm) of each row, NaN where not measured, finite values
            > 0 (shape (n,)), or None.

    Returns:
        The validated calibration, thin cells removed.
    """
    arrays = {
        "direction": np.asarray(direction).astype(str),
        "stiffness_nm_per_rad": np.asarray(stiffness_nm_per_rad, np.float64),
        "depth_mm": np.asarray(depth_mm, np.float64),
        "prominence_n": np.asarray(prominence_n, np.float64),
    }
    n = arrays["prominence_n"].shape
    for name, a in arrays.items():
        if a.ndim != 1 or a.shape != n:
            raise ValueError(
                f"{name}: expected a 1-D array of the length of prominence_n {n}, got {a.shape}"
            )
    if n[0] == 0:
        raise ValueError("prominence_n: expected at least one calibration row, got none")
    if site is not None:
        raw = np.asarray(site)
        ok = raw.shape == n and np.issubdtype(raw.dtype, np.number)
        if ok:
            si = raw.astype(np.int64)
            ok = bool(np.all(np.isfinite(raw.astype(float)) & (si == raw) & (si >= -1)))
        if not ok:
            raise ValueError(f"site: expected one integer >= -1 per row (shape {n}), got "
                             f"{raw.dtype} of shape {raw.shape}")
        site = si
    if width_mm is not None:
        wa = np.asarray(width_mm, np.float64)
        if wa.shape != n or np.any(np.isfinite(wa) & (wa <= 0)) or np.any(np.isinf(wa)):
            raise ValueError(f"width_mm: expected one width > 0 mm (or NaN) per row (shape "
                             f"{n}), got shape {wa.shape}")
        width_mm = wa
    bad = ~np.isin(arrays["direction"], DIRECTIONS)
    if np.any(bad):
        i = int(np.argmax(bad))
        raise ValueError(
            f"direction: expected one of {DIRECTIONS}, got {arrays['direction'][i]!r} (row {i})"
        )
    f = arrays["prominence_n"]
    bad = ~np.isfinite(f) | (f < 0)
    if np.any(bad):
        i = int(np.argmax(bad))
        raise ValueError(
            f"prominence_n: expected finite prominences >= 0 N, got {f[i]} (row {i}; "
            f"{int(bad.sum())} such rows)"
        )
    k = arrays["stiffness_nm_per_rad"]
    lo, hi = stiffness_range
    bad = ~np.isfinite(k) | (k < lo - 1e-9) | (k > hi + 1e-9)
    if np.any(bad):
        i = int(np.argmax(bad))
        raise ValueError(
            f"stiffness_nm_per_rad: expected a stiffness in the probe's range [{lo}, {hi}] "
            f"Nm/rad, got {k[i]} (row {i})"
        )
    d = arrays["depth_mm"]
    bad = np.isinf(d) | (d < 0)
    if np.any(bad):
        i = int(np.argmax(bad))
        raise ValueError(
            f"depth_mm: expected a depth >= 0 mm or empty/NaN for no nodule, got {d[i]} "
            f"(row {i})"
        )
    # snap stiffnesses within STIFFNESS_ATOL onto one level (CSV round-off)
    levels = np.unique(np.round(k, 6))
    k = levels[np.argmin(np.abs(k[:, None] - levels[None, :]), axis=1)]
    keep = np.ones(n, bool)
    notes = list(exclusions)
    for dirn in DIRECTIONS:
        for kk in levels:
            for dd in [*np.unique(d[np.isfinite(d)]), np.nan]:
                cell = (arrays["direction"] == dirn) & (k == kk)
                cell &= np.isnan(d) if np.isnan(dd) else (d == dd)
                count = int(cell.sum())
                if 0 < count < min_trials:
                    keep &= ~cell
                    notes.append(
                        f"excluded {dirn} K={kk:g} Nm/rad {condition_label(dd)}: {count} "
                        f"trial(s), fewer than the {min_trials} a density needs"
                    )
    if len(notes) > len(exclusions):
        warnings.warn(
            "calibration: " + "; ".join(notes[len(exclusions):]), UserWarning, stacklevel=2
        )
    if not np.any(keep):
        raise ValueError(
            f"prominence_n: every cell has fewer than {min_trials} trials; nothing to fit"
        )
    return Calibration(
        arrays["direction"][keep], k[keep], d[keep], f[keep], str(source), bool(synthetic),
        str(tissue), tuple(notes), None if site is None else site[keep],
        None if width_mm is None else width_mm[keep],
    )


def concat(calibrations, *, source: str = "pool", tissue: str | None = None) -> Calibration:
    """The rows of several calibrations as one (a pooled library of phantoms).

    Every row is kept (each input was validated already and pooled cells only grow);
    ``synthetic`` holds when every input is synthetic, and the inputs' exclusion notes are
    carried over.

    Args:
        calibrations: one or more :class:`Calibration`.
        source: the pooled calibration's source label.
        tissue: its tissue name (default: "pool of " and the inputs' tissues).

    Raises:
        ValueError: no calibration, or an item that is not a :class:`Calibration`.
    """
    cals = list(calibrations)
    if not cals:
        raise ValueError("calibrations: expected at least one Calibration to pool, got none")
    for i, c in enumerate(cals):
        if not isinstance(c, Calibration):
            raise ValueError(f"calibrations[{i}]: expected a Calibration, got "
                             f"{type(c).__name__}")
    cat = [np.concatenate([getattr(c, f) for c in cals]) for f in
           ("direction", "stiffness_nm_per_rad", "depth_mm", "prominence_n")]
    site = None
    if any(c.site is not None for c in cals):  # lines of different inputs stay apart
        parts, offset = [], 0
        for c in cals:
            s = np.full(len(c), -1, np.int64) if c.site is None else c.site
            parts.append(np.where(s >= 0, s + offset, -1))
            offset += int(s.max(initial=-1)) + 1
        site = np.concatenate(parts)
    width = None
    if any(c.width_mm is not None for c in cals):
        width = np.concatenate([np.full(len(c), np.nan) if c.width_mm is None else c.width_mm
                                for c in cals])
    name = tissue if tissue is not None else "pool of " + ", ".join(c.tissue for c in cals)
    return validate(*cat, source=source, synthetic=all(c.synthetic for c in cals),
                    tissue=name, min_trials=1,
                    exclusions=tuple(n for c in cals for n in c.exclusions), site=site,
                    width_mm=width)

