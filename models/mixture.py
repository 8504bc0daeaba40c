r"""The parametric likelihood p_K(F | d) and p_K(F | no nodule) of one sweep direction.

The paper fits one kernel density per (stiffness, depth) and interpolates the densities
linearly in depth (Likelihood functions section, Fig. 13). Here each density is a finite
mixture whose weights, locations and scales are *smooth functions* of the depth d (mm)
and the stiffness K (Nm/rad), so that every d in the calibrated depth range and every K
in the probe's range has a density, fitted jointly on all cells (SVI or NUTS, see
:mod:`fitting`).

Family: the default is the truncated normal (support F >= 0). Prominences are
non-negative and right-skewed; the signal pipeline clips a sweep without a peak to exactly
0 N (1.5 % of the simulated campaign's sweeps, mostly without a nodule), which the
log-normal cannot hold, while the truncated normal holds it and scored within 0.06
nats/observation of the log-normal on held-out trials (normal: within 0.03).

Parametrisation (C components, family ``"lognormal" | "truncnormal" | "normal"``, all
densities in the family's *working variable* y: y = log F for the log-normal, y = F
otherwise; ``center`` and ``spread`` are the mean and standard deviation of y over the
calibration rows with a nodule, ``nn_center`` / ``nn_spread`` over those without, fixed
at fit time so that the priors below are on a unit scale)::

    u = 2 (d - d_lo) / (d_hi - d_lo) - 1,   v = 2 (K - K_lo) / (K_hi - K_lo) - 1   in [-1, 1]
    B(d, K)  = P_i(u) P_j(v),  i <= depth_degree, j <= stiffness_degree   (Legendre, tensor)
    W(d, K)  = [P_0(u), ..., P_S(u), v],  S = shape_depth_degree           (shape basis)

    loc_0   = center + spread * B . loc_coef                 location of the main component
    log s_0 = log(spread) + B . log_scale_coef               scale of the main component
    logit_0 = 0,  logit_c = W . logit_coef[c-1]              mixture weights = softmax

and the extra components c = 1 .. C-1 (``component_form``)::

    "smooth" (default):  loc_c   = loc_0 + s_0 * (W . loc_shift[c-1])
                         log s_c = log s_{c-1} + g + softplus(W . scale_gap_raw[c-1])
    "shared" (files written before it existed; S = 1, W = [1, u, v]):
                         loc_c   = loc_0 + spread * loc_shift[c-1]
                         log s_c = log s_{c-1} + g + softplus(scale_gap_raw[c-1])

with g = ``scale_gap_floor`` (:data:`SCALE_GAP_FLOOR` = 0.2 from :func:`spec_for_data`;
0 in files written before it existed).

Why "smooth": the shape of a cell's density is not the same in every cell. In the simulated
campaign a lateral cell is five tight clusters (one per shift of the sweep toward the
joint) whose spacing scales with the cell's spread (0.07 N at 8 mm, 0.21 N at 2 mm, K =
0.94), and the longitudinal skew changes sign from depth to depth (+1 at 2 mm, -0.8 at
4 mm, +0.7 at 6 mm). A shift in units of the pooled ``spread`` and one constant shape
make the extra components too far apart in narrow cells and too close in wide ones;
shifts in units of the cell's own s_0 and weights, shifts and scale gaps smooth in depth
follow both (held-out trials of the key-0 campaign, mean log predictive density, nats
per observation, 2 components: lateral 1.14 -> 1.18, longitudinal 3.00 -> 3.01; with 3
components, the fitting default, 1.19 / 3.05; the KDE route 1.18 / 3.01).

Depth degree: :func:`spec_for_data` lowers ``depth_degree`` to (number of distinct
calibrated depths - 1). n depths fix a polynomial of degree n - 1 in depth; a higher
degree's extra coefficient is set by its prior alone and swings the density between the
calibrated depths. Measured on the key-0 campaign, fitting without the 6 mm rows and
scoring them (mean log predictive density, nats per observation; KDE route 0.82 lateral,
1.47 longitudinal): degree 3 on the three remaining depths gave 0.37 / -0.22, degree 2
gave 1.00 / 1.85 (2 components, "shared" form); the defaults (3 components, "smooth",
capped degree) 1.08 / 2.06. ``shape_depth_degree`` defaults to the same degree.

Zeros: the signal pipeline clips a sweep without a peak above its baseline to exactly
0 N (15 % of the simulated lateral no-nodule sweeps). A point mass under a continuous
density is an unbounded likelihood: the fit shrinks one component onto F = 0 (its scale
fell to ~1e-6 N and SVI never converged), and the density at 0 becomes e^200, which is
what a held-out score then rewards. The fit therefore reads F = 0 as "F within the zero
bin [0, delta]" and scores it by the mixture's mean density over the bin,
log(P(F <= delta) / delta) (:class:`ZeroBinned`; for the normal family the mass below 0
counts too, as the clip put it there), with delta = ``zero_bin_n`` =
:data:`ZERO_BIN_FRACTION` x the spread of the no-nodule prominences (0.01 N laterally on
the key-0 campaign). A spike narrower than the bin gains nothing, and the table the
controller uses (the density itself) is the one the fit scored, up to the bin average.

The no-nodule density has the same structure with its own parameters (block names
prefixed ``nn_``, scaled by ``nn_center`` / ``nn_spread``) on bases in K only (``P_j(v)``
and ``[1, v]``). Ordering the scales identifies the components (component 0 is the
sharpest, the others are wider "disturbed sweep" modes), so NUTS chains do not
label-switch.

Identifiability (the floor g): with g = 0 the ordering is not strict; a gap can tend to
0 (softplus of a large negative argument), where two components of nearly one scale
trade locations and weights along a flat ridge that the sampler cannot cross in finite
time. A least gap g makes every component at least e^g times wider than the previous one
in every cell, so no two components can coincide and the labels are fixed by
construction. Measured on the key-0 campaign (lateral, 2 components, NUTS from the
Laplace mode with a pilot mode search, 4 chains x 200 + 1000 draws): g = 0 gave R-hat 1.32
and 322 divergences with chains stuck 30 nats below one another, g = 0.2 gave R-hat 1.005
and no divergence; the SVI held-out score stayed above the KDE route's (README).

All blocks form one parameter vector ``theta`` (:func:`pack` / :func:`unpack`), with
independent normal priors (on the unit scale above; stated once here, built by
:func:`prior`, identical for the ``nn_`` blocks; "intercept" is the first column)::

    loc_coef, log_scale_coef:  Normal(0, 1); the intercepts Normal(0, 2) and Normal(-1, 1.5)
                               (a component is narrower than the spread over cells)
    loc_shift:                 "smooth": intercept Normal(0, 1.5) (in units of s_0), the
                               rest Normal(0, 0.5); "shared": Normal(0, 0.5)
    scale_gap_raw:             intercept Normal(0, 1.5) (a median scale ratio of
                               e^0.69 = 2), the rest Normal(0, 0.5)
    logit_coef:                Normal(0, 1); intercept Normal(-2, 1.5) (extra modes are
                               minor a priori, which shrinks towards fewer components)

Everything a tissue-level (transfer) layer needs is explicit: the shape over (d, K) lives
in the coefficient vectors, ``center``/``spread`` are the offset and gain of the working
variable, and :func:`mixture_params` is a pure function of a parameter dict, so a
hierarchical model can sample tissue-level offsets and call it.
"""

from __future__ import annotations

import functools
from dataclasses import asdict, dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import numpyro
import numpyro.distributions as dist
from jaxtyping import Array, Bool, Float, Int

from jaxpalp.grid import PROBE_STIFFNESS_RANGE
from jaxpalp.sensor import FAMILIES

#: Default component family: the prominence is a non-negative, right-skewed peak height
#: (see ``fitting.diagnostics.compare_families`` for the PSIS-LOO comparison on data).
DEFAULT_FAMILY = "truncnormal"
#: How the extra components relate to the main one (module docstring, "Components").
COMPONENT_FORMS = ("shared", "smooth")
#: Default width of the zero bin, as a fraction of the no-nodule rows' spread (see "Zeros").
ZERO_BIN_FRACTION = 0.5
#: Default least log-scale gap between successive components (module docstring,
#: "Identifiability"): component c is at least e^0.2 = 1.22 times wider than c - 1.
SCALE_GAP_FLOOR = 0.2


@dataclass(frozen=True)
class MixtureSpec:
    """Static description of one direction's mixture (hyper-parameters and data scaling).

    Args:
        family: component family, one of ``jaxpalp.sensor.FAMILIES``.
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
        if self.family not in FAMILIES:
            raise ValueError(f"family: expected one of {FAMILIES}, got {self.family!r}")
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
                # files written before the zero bin existed fitted zeros by their density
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
    """y = log F (lognormal) or y = F (normal, truncnormal)."""
    f = np.asarray(prominence_n, np.float64)
    if family == "lognormal":
        return np.log(np.maximum(f, 1e-12))
    return f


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
    fit (module docstring, "Zeros"); default :data:`ZERO_BIN_FRACTION` times the spread of
    the no-nodule rows.

    Raises:
        ValueError: if the family is the log-normal and some prominence is 0 N (outside
            its support), or no row has a nodule.
    """
    f = np.asarray(prominence_n, np.float64)
    d = np.asarray(depth_mm, np.float64)
    if family == "lognormal" and np.any(f <= 0):
        raise ValueError(
            f"prominence_n: the lognormal family needs prominences > 0 N; {int(np.sum(f <= 0))} "
            f"rows are 0 N (use family='truncnormal')"
        )
    depths = d[np.isfinite(d)]
    if depths.size == 0:
        raise ValueError("depth_mm: expected some rows with a nodule depth, got none")
    lo, hi = float(depths.min()), float(depths.max())
    # n distinct depths determine a polynomial of degree n - 1 in depth; a higher degree's
    # extra coefficients are set by their prior alone (module docstring, "Depth degree")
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


def site_shapes(spec: MixtureSpec) -> dict[str, tuple[int, ...]]:
    """Name and shape of every named block of the parameter vector ``theta``, in order."""
    extra = spec.n_components - 1
    nk = spec.stiffness_degree + 1
    shapes = {
        "loc_coef": (spec.n_basis,), "log_scale_coef": (spec.n_basis,),
        "nn_loc_coef": (nk,), "nn_log_scale_coef": (nk,),
    }
    nw = spec.shape_depth_degree + 2
    if extra and spec.component_form == "shared":
        shapes |= {
            "loc_shift": (extra,), "scale_gap_raw": (extra,), "logit_coef": (extra, nw),
            "nn_loc_shift": (extra,), "nn_scale_gap_raw": (extra,),
            "nn_logit_coef": (extra, 2),
        }
    elif extra:
        shapes |= {
            "loc_shift": (extra, nw), "scale_gap_raw": (extra, nw), "logit_coef": (extra, nw),
            "nn_loc_shift": (extra, 2), "nn_scale_gap_raw": (extra, 2),
            "nn_logit_coef": (extra, 2),
        }
    return shapes


def n_params(spec: MixtureSpec) -> int:
    """Length of the parameter vector ``theta``."""
    return int(sum(np.prod(s) for s in site_shapes(spec).values()))


def prior(spec: MixtureSpec) -> tuple[np.ndarray, np.ndarray]:
    """Prior mean and sd of ``theta`` (independent normals; module docstring)."""
    loc, scale = {}, {}
    for name, shape in site_shapes(spec).items():
        m, sd = np.zeros(shape), np.ones(shape)
        base = name.removeprefix("nn_")
        if base == "loc_coef":
            sd[0] = 2.0
        elif base == "log_scale_coef":
            m[0], sd[0] = -1.0, 1.5
        elif base == "loc_shift" and m.ndim == 1:
            sd[:] = 0.5
        elif base == "loc_shift":
            sd[:, 0], sd[:, 1:] = 1.5, 0.5
        elif base == "scale_gap_raw" and m.ndim == 1:
            sd[:] = 1.5
        elif base == "scale_gap_raw":
            sd[:, 0], sd[:, 1:] = 1.5, 0.5
        elif base == "logit_coef":
            m[:, 0], sd[:, 0] = -2.0, 1.5
        loc[name], scale[name] = m, sd
    return pack(loc, spec), pack(scale, spec)


def pack(named: dict, spec: MixtureSpec):
    """Named blocks (leading batch dims allowed) -> ``theta`` of shape (..., n_params)."""
    shapes = site_shapes(spec)
    parts = []
    for name, shape in shapes.items():
        a = jnp.asarray(named[name]) if not isinstance(named[name], np.ndarray) else named[name]
        batch = a.shape[: a.ndim - len(shape)]
        parts.append(a.reshape((*batch, -1)))
    xp = np if all(isinstance(p, np.ndarray) for p in parts) else jnp
    return xp.concatenate(parts, axis=-1)


def unpack(theta, spec: MixtureSpec) -> dict:
    """``theta`` of shape (..., n_params) -> named blocks of shape (..., *block_shape)."""
    out, i = {}, 0
    batch = theta.shape[:-1]
    for name, shape in site_shapes(spec).items():
        n = int(np.prod(shape))
        out[name] = theta[..., i : i + n].reshape((*batch, *shape))
        i += n
    return out


def sample_params(spec: MixtureSpec) -> dict:
    """Sample the parameter vector (one NumPyro site, ``theta``) and return its blocks.

    One vector site rather than one site per block: the autoguide and the ELBO then
    trace a handful of operations instead of ten sites' worth, which cuts XLA compile
    time several-fold for the same model.
    """
    m, sd = prior(spec)
    theta = numpyro.sample("theta", dist.Normal(jnp.asarray(m), jnp.asarray(sd)).to_event(1))
    return unpack(theta, spec)


def _head_params(p: dict, prefix: str, basis, wbasis, scaling, spec: MixtureSpec):
    center, spread = (scaling[2], scaling[3]) if prefix else (scaling[0], scaling[1])
    loc0 = center + spread * (basis @ p[prefix + "loc_coef"])
    log_s0 = jnp.log(spread) + basis @ p[prefix + "log_scale_coef"]
    n = basis.shape[0]
    if spec.n_components == 1:
        return jnp.zeros((n, 1)), loc0[:, None], jnp.exp(log_s0)[:, None]
    if spec.component_form == "shared":
        shift = spread * p[prefix + "loc_shift"][None, :]
        gaps = jnp.broadcast_to(
            spec.scale_gap_floor + jax.nn.softplus(p[prefix + "scale_gap_raw"]),
            (n, shift.shape[1]))
    else:
        shift = jnp.exp(log_s0)[:, None] * (wbasis @ p[prefix + "loc_shift"].T)
        gaps = spec.scale_gap_floor + jax.nn.softplus(wbasis @ p[prefix + "scale_gap_raw"].T)
    loc = jnp.concatenate([loc0[:, None], loc0[:, None] + shift], axis=1)
    log_s = log_s0[:, None] + jnp.concatenate(
        [jnp.zeros((n, 1)), jnp.cumsum(gaps, axis=1)], axis=1)
    logits = jnp.concatenate([jnp.zeros((n, 1)), wbasis @ p[prefix + "logit_coef"].T], axis=1)
    return logits, loc, jnp.exp(log_s)


def mixture_params(
    params: dict, x: Design, spec: MixtureSpec
) -> tuple[Float[Array, "n C"], Float[Array, "n C"], Float[Array, "n C"]]:
    """Mixture logits, component locations and scales at every design point (pure JAX).

    Args:
        params: the named blocks of :func:`unpack` (one draw; no batch dims).
        x: the design points.
        spec: the mixture's spec.

    Returns:
        (logits, loc, scale) per *cell*, each of shape (m, n_components); loc / scale are
        those of the family's working variable (see the module docstring). Index with
        ``x.cell`` for the points (:func:`row_params`).
    """
    nod = _head_params(params, "", x.basis, x.weight_basis, x.scaling, spec)
    nn = _head_params(params, "nn_", x.nn_basis, x.nn_weight_basis, x.scaling, spec)
    m = jnp.asarray(x.nodule)[:, None]
    return tuple(jnp.where(m, a, b) for a, b in zip(nod, nn, strict=True))


def component_distribution(family: str, loc, scale) -> dist.Distribution:
    """The NumPyro distribution of one family's components (batch shape of loc)."""
    if family == "lognormal":
        return dist.LogNormal(loc, scale)
    if family == "truncnormal":
        return dist.TruncatedNormal(loc, scale, low=0.0)
    if family == "normal":
        return dist.Normal(loc, scale)
    raise ValueError(f"family: expected one of {FAMILIES}, got {family!r}")


def row_params(params: dict, x: Design, spec: MixtureSpec):
    """:func:`mixture_params` gathered to the n points, each of shape (n, n_components)."""
    return tuple(a[x.cell] for a in mixture_params(params, x, spec))


class TruncatedNormalMixture(dist.Distribution):
    """A finite mixture of normals each truncated to F >= 0 (batch shape of ``logits[..., 0]``).

    NumPyro's ``MixtureSameFamily`` refuses components whose support is a parametrised
    constraint (a truncated normal's ``GreaterThanEq(0)``), although here all components
    share the support [0, inf). This class is that mixture, written out:
    log p(F) = logsumexp_c(log w_c + log N(F; loc_c, scale_c) - log Phi(loc_c / scale_c)),
    with ``log_mass = log Phi(loc / scale)`` passed in when the caller computed it once per
    cell (the expensive part).
    """

    arg_constraints = {
        "logits": dist.constraints.real_vector,
        "loc": dist.constraints.real_vector,
        "scale": dist.constraints.independent(dist.constraints.positive, 1),
    }
    support = dist.constraints.nonnegative
    reparametrized_params = []

    def __init__(self, logits, loc, scale, log_mass=None, *, validate_args=None):
        self.logits, self.loc, self.scale = jnp.broadcast_arrays(logits, loc, scale)
        if log_mass is None:
            log_mass = jax.scipy.special.log_ndtr(self.loc / self.scale)
        self.log_mass = jnp.broadcast_to(log_mass, self.loc.shape)
        super().__init__(batch_shape=self.logits.shape[:-1], validate_args=validate_args)

    def log_prob(self, value):
        f = jnp.asarray(value)[..., None]
        z = (f - self.loc) / self.scale
        lp = -0.5 * z * z - jnp.log(self.scale) - 0.5 * np.log(2 * np.pi) - self.log_mass
        lp = jnp.where(f >= 0, lp, -jnp.inf)
        lw = jax.nn.log_softmax(self.logits, axis=-1)
        return jax.scipy.special.logsumexp(lw + lp, axis=-1)

    def sample(self, key, sample_shape=()):
        k_c, k_x = jax.random.split(key)
        shape = sample_shape + self.batch_shape
        c = jax.random.categorical(k_c, self.logits, shape=shape)
        comps = dist.TruncatedNormal(self.loc, self.scale, low=0.0)
        x = comps.sample(k_x, sample_shape)
        return jnp.take_along_axis(x, c[..., None], axis=-1)[..., 0]


def mixture_distribution(params: dict, x: Design, spec: MixtureSpec) -> dist.Distribution:
    """p(F | d, K) at every design point, batch shape (n,): a ``MixtureSameFamily`` of
    log-normals or normals, or a :class:`TruncatedNormalMixture`."""
    logits, loc, scale = mixture_params(params, x, spec)
    c = x.cell
    if spec.family == "truncnormal":
        log_mass = jax.scipy.special.log_ndtr(loc / scale)
        return TruncatedNormalMixture(logits[c], loc[c], scale[c], log_mass[c])
    return dist.MixtureSameFamily(
        dist.Categorical(logits=logits[c]), component_distribution(spec.family, loc[c], scale[c])
    )


def log_mass_below(family: str, loc, scale, upper):
    """log P(F <= upper) of each component (F >= 0 for the truncated normal; the normal's
    mass below 0 counts: a clipped prominence of 0 N was a latent value <= 0)."""
    log_ndtr = jax.scipy.special.log_ndtr
    if family == "lognormal":
        return log_ndtr((jnp.log(upper) - loc) / scale)
    if family == "normal":
        return log_ndtr((upper - loc) / scale)
    if family != "truncnormal":
        raise ValueError(f"family: expected one of {FAMILIES}, got {family!r}")
    # P(0 <= X <= b) / P(X >= 0) for X ~ N(loc, scale), from the tail that does not cancel:
    # lower tails when loc >= 0, upper tails when loc < 0 (log(e^a - e^b), b < a, written
    # a + log(-expm1(b - a)), clamped away from b = a where float32 cannot tell them apart)
    z0, z1 = -loc / scale, (upper - loc) / scale
    a, b = log_ndtr(z1), log_ndtr(z0)
    top, bot = log_ndtr(-z0), log_ndtr(-z1)
    lower_form = a + jnp.log(-jnp.expm1(jnp.minimum(b - a, -1e-6))) - top
    upper_form = jnp.log(-jnp.expm1(jnp.minimum(bot - top, -1e-6)))
    return jnp.where(loc >= 0, lower_form, upper_form)


class ZeroBinned(dist.Distribution):
    """p(F | d, K) at calibration rows as the fit scores them (batch shape (n,)).

    For F > 0 the mixture's log density, for F = 0 the mean density over the zero bin
    (module docstring, "Zeros"). Everything but the rows' own F is computed once per
    cell and reaches the rows in one gather (one scatter-add in the gradient, instead of
    one per quantity): per row r in cell k, with y the working variable,

        log p(F_r) = logsumexp_c(a_kc - (y_r - mu_kc)^2 / (2 s_kc^2)) - [log F_r, lognormal]
        a_kc       = log w_kc - log s_kc - log sqrt(2 pi) - [log Phi(mu_kc / s_kc), truncnormal]

    Sampling is the mixture's (:func:`mixture_distribution`).
    """

    arg_constraints = {}
    reparametrized_params = []

    def __init__(self, params: dict, x: Design, spec: MixtureSpec, *, validate_args=None):
        self._sampler = functools.partial(mixture_distribution, params, x, spec)
        self.family = spec.family
        logits, loc, scale = mixture_params(params, x, spec)
        lw = jax.nn.log_softmax(logits, axis=-1)
        a = lw - jnp.log(scale) - 0.5 * np.log(2.0 * np.pi)
        if spec.family == "truncnormal":
            a = a - jax.scipy.special.log_ndtr(loc / scale)
        at_zero = jax.scipy.special.logsumexp(
            a - 0.5 * jnp.square(loc / scale), axis=-1) if spec.family != "lognormal" \
            else jnp.full(loc.shape[:1], -jnp.inf)
        binned = zero_bin_log_density(logits, loc, scale, x.zero_bin, spec.family)
        log_zero = jnp.where(x.zero_bin > 0, binned, at_zero)
        table = jnp.concatenate([a, loc, 1.0 / scale, log_zero[:, None]], axis=1)
        rows = table[x.cell]  # one gather of every per-cell quantity
        c = loc.shape[1]
        self.a, self.mu, self.inv_s = rows[:, :c], rows[:, c:2 * c], rows[:, 2 * c:3 * c]
        self.log_zero = rows[:, 3 * c]
        super().__init__(batch_shape=self.log_zero.shape, validate_args=validate_args)

    @property
    def support(self):
        return dist.constraints.positive if self.family == "lognormal" else \
            dist.constraints.real if self.family == "normal" else dist.constraints.nonnegative

    def log_prob(self, value):
        f = jnp.asarray(value)
        zero = f <= 0
        if self.family == "lognormal":
            y = jnp.log(jnp.where(zero, 1.0, f))
        else:
            y = f
        z = (y[:, None] - self.mu) * self.inv_s
        lp = jax.scipy.special.logsumexp(self.a - 0.5 * z * z, axis=-1)
        if self.family == "lognormal":
            lp = lp - y
        return jnp.where(zero, self.log_zero, lp)

    def sample(self, key, sample_shape=()):
        return self._sampler().sample(key, sample_shape)


def zero_bin_log_density(logits, loc, scale, zero_bin, family: str):
    """log(P(F <= delta) / delta) under the mixture (logits, loc, scale), shape (..., ).

    ``zero_bin`` (delta, N) <= 0 gives the density at 0 instead (no bin).
    """
    width = jnp.where(zero_bin > 0, zero_bin, 1.0)
    lw = jax.nn.log_softmax(logits, axis=-1)
    binned = jax.scipy.special.logsumexp(
        lw + log_mass_below(family, loc, scale, width), axis=-1) - jnp.log(width)
    return binned


def calibration_distribution(params: dict, x: Design, spec: MixtureSpec) -> dist.Distribution:
    """The distribution the *fit* scores calibration rows with (a :class:`ZeroBinned`):
    :func:`mixture_distribution` with a prominence of 0 N read as the zero bin
    ``x.zero_bin`` (the mixture's density at 0 when ``zero_bin`` is 0)."""
    return ZeroBinned(params, x, spec)


def likelihood_model(x: Design, prominence_n=None, *, spec: MixtureSpec) -> None:
    """The NumPyro model of one direction's calibration rows.

    Args:
        x: the rows' design (see :func:`design`).
        prominence_n: observed F (N), shape (n,), or None to sample from the prior
            predictive.
        spec: the mixture's spec (static).
    """
    params = sample_params(spec)
    mix = calibration_distribution(params, x, spec)
    with numpyro.plate("obs", x.cell.shape[0]):
        numpyro.sample("F", mix, obs=prominence_n)


@functools.partial(jax.jit, static_argnames="spec")
def _log_prob(params: dict, x: Design, f, spec: MixtureSpec):
    return mixture_distribution(params, x, spec).log_prob(f)


@functools.partial(jax.jit, static_argnames="spec")
def _batched_log_prob(draws: dict, x: Design, f, spec: MixtureSpec):
    return jax.lax.map(lambda p: mixture_distribution(p, x, spec).log_prob(f), draws)


def _jnp_design(depth_mm, stiffness_nm_per_rad, spec: MixtureSpec) -> Design:
    return Design(*(jnp.asarray(a) for a in design(depth_mm, stiffness_nm_per_rad, spec)))


def log_prob(params: dict, spec: MixtureSpec, f, depth_mm, stiffness_nm_per_rad) -> jax.Array:
    """log p(F | d, K) at rows (d NaN: no nodule) for one parameter draw, shape (n,)."""
    x = _jnp_design(depth_mm, stiffness_nm_per_rad, spec)
    p = {k: jnp.asarray(v) for k, v in params.items()}
    return _log_prob(p, x, jnp.atleast_1d(jnp.asarray(f)), spec)


def batched_log_prob(draws: dict, spec: MixtureSpec, f, depth_mm, stiffness_nm_per_rad):
    """log p(F | d, K, theta_s) for each of S draws (leading dim S of every block), (S, n)."""
    x = _jnp_design(depth_mm, stiffness_nm_per_rad, spec)
    p = {k: jnp.asarray(v) for k, v in draws.items()}
    return _batched_log_prob(p, x, jnp.atleast_1d(jnp.asarray(f)), spec)
