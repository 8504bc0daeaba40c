"""The static description of one direction's mixture (:class:`MixtureSpec`) and its
scaling to calibration rows (:func:`spec_for_data`)."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import jax
import jax.numpy as jnp
import numpy as np

from jaxpalp import families
from jaxpalp.grid import PROBE_STIFFNESS_RANGE

#: Default component family: the prominence is a non-negative, right-skewed peak height
#: (see ``fitting.diagnostics.compare_families`` for the PSIS-LOO comparison on data).
DEFAULT_FAMILY = "truncnormal"
#: How the extra components relate to the main one (``models.mixture``'s docstring).
COMPONENT_FORMS = ("shared", "smooth")
#: Default width of the zero bin, as a fraction of the no-nodule rows' spread
#: (``docs/models.md``, "Zeros").
ZERO_BIN_FRACTION = 0.5
#: Default least log-scale gap between successive components (``docs/models.md``,
#: "Identifiability"): component c is at least e^0.2 = 1.22 times wider than c - 1.
SCALE_GAP_FLOOR = 0.2


@dataclass(frozen=True)
class MixtureSpec:
    """Static description of one direction's mixture (hyper-parameters and data scaling).

    Args:
        family: component family, one of ``jaxpalp.families.FAMILIES``.
        n_components: number of mixture components C >= 1.
        depth_degree: Legendre degree in depth of locations and log-scales (>= 0).
        stiffness_degree: Legendre degree in stiffness (>= 0).
        depth_range_mm: (d_lo, d_hi) mapped to [-1, 1]; the calibrated depths' range.
        stiffness_range_nm_per_rad: (K_lo, K_hi) mapped to [-1, 1]; the probe's range.
        center: mean of the working variable over the rows with a nodule.
        spread: standard deviation of the working variable over those rows (> 0).
        nn_center, nn_spread: the same over the rows without a nodule.
    """

    family: str = DEFAULT_FAMILY
    n_components: int = 2
    depth_degree: int = 3
    stiffness_degree: int = 3
    depth_range_mm: tuple[float, float] = (2.0, 8.0)
    stiffness_range_nm_per_rad: tuple[float, float] = PROBE_STIFFNESS_RANGE
    center: float = 0.0
    spread: float = 1.0
    nn_center: float = 0.0
    nn_spread: float = 1.0
    zero_bin_n: float = 0.0
    component_form: str = "shared"
    shape_depth_degree: int = 1
    scale_gap_floor: float = 0.0

    def __post_init__(self):
        families.check(self.family)
        for name in ("n_components", "depth_degree", "stiffness_degree", "shape_depth_degree"):
            v = getattr(self, name)
            lo = 1 if name == "n_components" else 0
            if not isinstance(v, (int, np.integer)) or v < lo or v > 8:
                raise ValueError(f"{name}: expected an integer in [{lo}, 8], got {v!r}")
        for name in ("depth_range_mm", "stiffness_range_nm_per_rad"):
            lo, hi = getattr(self, name)
            if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
                raise ValueError(f"{name}: expected finite (lo, hi) with lo < hi, got {(lo, hi)}")
        for c, sp in (("center", "spread"), ("nn_center", "nn_spread")):
            cv, sv = getattr(self, c), getattr(self, sp)
            if not (np.isfinite(sv) and sv > 0 and np.isfinite(cv)):
                raise ValueError(
                    f"{sp}: expected a finite scale > 0 and a finite {c}, got {c}={cv}, "
                    f"{sp}={sv}"
                )
        if self.component_form not in COMPONENT_FORMS:
            raise ValueError(
                f"component_form: expected one of {COMPONENT_FORMS}, got "
                f"{self.component_form!r}"
            )
        if not (np.isfinite(self.scale_gap_floor) and 0 <= self.scale_gap_floor <= 2):
            raise ValueError(
                f"scale_gap_floor: expected a finite log-scale gap in [0, 2], got "
                f"{self.scale_gap_floor}"
            )
        if not (np.isfinite(self.zero_bin_n) and self.zero_bin_n >= 0):
            raise ValueError(f"zero_bin_n: expected a finite width >= 0 N, got {self.zero_bin_n}")

    @property
    def n_basis(self) -> int:
        return (self.depth_degree + 1) * (self.stiffness_degree + 1)

    def to_attrs(self) -> dict:
        """Flat attributes (for netCDF)."""
        a = asdict(self)
        for name in ("depth_range_mm", "stiffness_range_nm_per_rad"):
            a[name] = list(a[name])
        return a

    @classmethod
    def from_attrs(cls, attrs: dict) -> MixtureSpec:
        """Inverse of :meth:`to_attrs` (missing fields raise ``ValueError``)."""
        try:
            return cls(
                family=str(attrs["family"]),
                n_components=int(attrs["n_components"]),
                depth_degree=int(attrs["depth_degree"]),
                stiffness_degree=int(attrs["stiffness_degree"]),
                depth_range_mm=tuple(float(v) for v in np.ravel(attrs["depth_range_mm"])),
                stiffness_range_nm_per_rad=tuple(
                    float(v) for v in np.ravel(attrs["stiffness_range_nm_per_rad"])
                ),
                center=float(attrs["center"]),
                spread=float(attrs["spread"]),
                nn_center=float(attrs["nn_center"]),
                nn_spread=float(attrs["nn_spread"]),
                # a file without the zero bin (zero_bin_n absent) fitted zeros by their density
                zero_bin_n=float(attrs.get("zero_bin_n", 0.0)),
                # ... and had the shared component form with logits on [1, u, v]
                component_form=str(attrs.get("component_form", "shared")),
                shape_depth_degree=int(attrs.get("shape_depth_degree", 1)),
                # ... and scale gaps without a floor
                scale_gap_floor=float(attrs.get("scale_gap_floor", 0.0)),
            )
        except KeyError as e:
            raise ValueError(f"mixture spec: missing attribute {e}") from e


def working_variable(family: str, prominence_n) -> np.ndarray:
    """The family's working variable y of prominences F (N), float64: y = log F for the
    log-normal, y = F otherwise (``jaxpalp.families``)."""
    f = np.asarray(prominence_n, np.float64)
    with jax.enable_x64(True):
        return np.asarray(families.get(family).working(jnp.asarray(f)), np.float64)


def spec_for_data(
    prominence_n,
    depth_mm,
    *,
    family: str = DEFAULT_FAMILY,
    n_components: int = 3,
    depth_degree: int = 3,
    stiffness_degree: int = 3,
    stiffness_range_nm_per_rad: tuple[float, float] = PROBE_STIFFNESS_RANGE,
    zero_bin_n: float | None = None,
    component_form: str = "smooth",
    shape_depth_degree: int | None = None,
    scale_gap_floor: float = SCALE_GAP_FLOOR,
) -> MixtureSpec:
    """A :class:`MixtureSpec` scaled to one direction's calibration rows.

    ``zero_bin_n`` (N): the width of the bin a prominence of exactly 0 N stands for in the
    fit (``docs/models.md``, "Zeros"); default :data:`ZERO_BIN_FRACTION` times the spread of
    the no-nodule rows.

    Raises:
        ValueError: if some prominence is outside the family's support (0 N for the
            log-normal), or no row has a nodule.
    """
    f = np.asarray(prominence_n, np.float64)
    d = np.asarray(depth_mm, np.float64)
    fam = families.get(family)
    with jax.enable_x64(True):
        outside = ~np.asarray(fam.in_support(jnp.asarray(f)))
    if np.any(outside):
        raise ValueError(
            f"prominence_n: the {family} family needs prominences in its support "
            f"({fam.support}); {int(np.sum(outside))} rows are outside it, e.g. "
            f"{f[outside][0]} N (use family='truncnormal' for prominences >= 0 N)"
        )
    depths = d[np.isfinite(d)]
    if depths.size == 0:
        raise ValueError("depth_mm: expected some rows with a nodule depth, got none")
    lo, hi = float(depths.min()), float(depths.max())
    # n distinct depths determine a polynomial of degree n - 1 in depth; a higher degree's
    # extra coefficients are set by their prior alone (docs/models.md, "Depth degree")
    depth_degree = min(int(depth_degree), np.unique(depths).size - 1)
    if hi - lo < 1e-9:
        lo, hi = lo - 1.0, hi + 1.0
    y = working_variable(family, f)
    nod = np.isfinite(d)

    def moments(v):
        if v.size == 0:  # no row of this kind: the pooled moments stand in
            v = y
        sd = float(np.std(v))
        return float(np.mean(v)), sd if v.size > 1 and sd > 0 else 1.0

    (c, s), (nc, ns) = moments(y[nod]), moments(y[~nod])
    if zero_bin_n is None:
        zero_bin_n = ZERO_BIN_FRACTION * float(np.std(f[~nod]) if np.sum(~nod) > 1 else np.std(f))
    return MixtureSpec(
        family=family, n_components=n_components, depth_degree=depth_degree,
        stiffness_degree=stiffness_degree, depth_range_mm=(lo, hi),
        stiffness_range_nm_per_rad=tuple(float(v) for v in stiffness_range_nm_per_rad),
        center=c, spread=s, nn_center=nc, nn_spread=ns, zero_bin_n=float(zero_bin_n),
        component_form=component_form,
        shape_depth_degree=depth_degree if shape_depth_degree is None else shape_depth_degree,
        scale_gap_floor=float(scale_gap_floor),
    )
