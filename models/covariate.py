r"""A likelihood conditioned on the tissue's covariates: the tissue-level parameters of
:mod:`models.hierarchical` as smooth functions of what a lab knows about a phantom, plus a
latent tissue effect for what it does not know (the paper's Discussion: "new models able
to predict the kinesthetic force uncertainties" for other thicknesses, nodule sizes and
sweep speeds).

The single-tissue mixture (:mod:`models.mixture`) gives p_K(F | d) and p_K(F | no nodule)
on Legendre bases in depth d and stiffness K, with coefficients ``theta``; a tissue moves
``theta`` by the seven parameters phi of :data:`models.hierarchical.TISSUE_PARAMS`
(prominence offset, depth contrast, stiffness response, noise scale; the same for the
no-nodule density) exactly, by :func:`models.hierarchical.apply_tissue`. Here phi of
tissue t is a function of its covariates c_t (:data:`COVARIATES`: layer thickness, nodule
diameter, sweep speed, indentation, the silicone's shear modulus where known)::

    u_j      = 2 (c_j - lo_j) / (hi_j - lo_j) - 1          c_j scaled to the library's span
    B(c)     = [P_1(u_1) .. P_q(u_1), P_1(u_2) .. P_q(u_J)]  Legendre, no P_0, no interactions
    phi_t    = b + B(c_t) W + tau * z_t                     (7 tissue parameters)

    theta    = shape_loc + shape_scale e,   e ~ Normal(0, 1)    shared shape (pooled fit)
    b        = s m,                         m ~ Normal(0, 1)    intercept
    omega    = s h_w,                       h_w ~ HalfNormal(1) shrinkage scale per parameter
    W[i, p]  = omega_p rho^(deg(i) - 1) w[i, p],  w ~ Normal(0, 1)   covariate effects
    tau      = s h,                         h ~ HalfNormal(1)   latent tissue effect's sd
    z_t ~ Normal(0, 1)                                          latent tissue effect
    F_r ~ p(F | d_r, K_r; apply_tissue(theta, phi_{t_r}))

with s the hyper-scale :data:`models.hierarchical.DEFAULT_POPULATION_SCALE` (the unit of
each tissue parameter) and rho = :data:`DEGREE_SHRINK` (each higher Legendre degree is
shrunk by a further factor: a smooth response is preferred; the per-parameter omega is
learnt, so a parameter no covariate moves shrinks its whole row of W towards 0). All
latents are non-centred (one data-free start, an isotropic geometry for NUTS).

What the covariates do not say (the exact modulus when it is not known, friction, surface
quality, a campaign's nodule sites) is the latent effect tau z_t: its population spread
tau is what a zero-shot prediction for a new phantom integrates over
(:func:`phi_predictive`), and what a few labelled sweeps then pin down.

A covariate listed in :attr:`CovariateSpec.optional` may be unknown at prediction time
(the modulus, where a lab does not know it): it is then integrated over the library's
span, uniformly. Covariates outside the span warn (the polynomial extrapolates) and are
refused beyond :data:`MAX_EXTRAPOLATION` of the span on either side.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np
import numpyro
import numpyro.distributions as dist
from jaxtyping import Array, Float, Int

from .hierarchical import N_TISSUE, tissue_distribution
from .mixture import Design, MixtureSpec
from .site import grouped_log_lik

__all__ = [
    "COVARIATES", "COVARIATE_SCHEMA", "COVARIATE_SCHEMA_VERSION", "DEGREE_SHRINK",
    "MAX_EXTRAPOLATION", "CovariateSpanWarning", "CovariateSpec", "covariate_model",
    "phi_mean",
]

#: The covariates a model may use: name -> what it is and where a lab gets it.
COVARIATES = {
    "thickness_mm": "layer thickness (mm; the phantom map's thickness_mm)",
    "nodule_diameter_mm": "nodule diameter (mm; the phantom map's nodules[].diameter_mm)",
    "speed_mm_s": "sweep speed (mm/s; the protocol's, --speed-mm-s)",
    "indentation_mm": "indentation of the direction's sweeps (mm; the protocol's, "
                      "--indentation-mm)",
    "shear_modulus_kpa": "the silicone's shear modulus (kPa; the phantom map's "
                         "tissue.shear_modulus_kpa or simulation.shear_modulus_kpa, where "
                         "known)",
}
#: Schema of the covariate block stored with a model (``fitting.transfer.covariate``).
COVARIATE_SCHEMA, COVARIATE_SCHEMA_VERSION = "jaxpalp.covariate_model", 1
#: Extra prior shrinkage of each higher Legendre degree of the covariate basis.
DEGREE_SHRINK = 0.5
#: Furthest a covariate may lie outside the library's span, as a fraction of the span.
MAX_EXTRAPOLATION = 0.5


class CovariateSpanWarning(UserWarning):
    """A covariate outside the library's span: the prediction extrapolates."""


@dataclass(frozen=True)
class CovariateSpec:
    """Which covariates a model uses, their library span and the basis degree.

    Args:
        names: covariates, each a key of :data:`COVARIATES`, no repeats.
        lo, hi: the library's span of each (lo < hi), mapped to [-1, 1].
        degree: Legendre degree q >= 1 per covariate (no interactions).
        optional: names that may be unknown at prediction time (integrated over the span).
    """

    names: tuple[str, ...]
    lo: tuple[float, ...]
    hi: tuple[float, ...]
    degree: int = 2
    optional: tuple[str, ...] = ()

    def __post_init__(self):
        names = tuple(str(n) for n in self.names)
        if not names:
            raise ValueError("covariates.names: expected at least one covariate, got none")
        bad = [n for n in names if n not in COVARIATES]
        if bad:
            raise ValueError(f"covariates.names: expected names from {list(COVARIATES)}, "
                             f"got {bad}")
        if len(set(names)) != len(names):
            raise ValueError(f"covariates.names: expected no repeats, got {list(names)}")
        lo = np.asarray(self.lo, np.float64)
        hi = np.asarray(self.hi, np.float64)
        for label, a in (("lo", lo), ("hi", hi)):
            if a.shape != (len(names),) or not np.all(np.isfinite(a)):
                raise ValueError(f"covariates.{label}: expected {len(names)} finite values, "
                                 f"got {a.tolist()}")
        if np.any(hi <= lo):
            j = int(np.flatnonzero(hi <= lo)[0])
            raise ValueError(
                f"covariates.{names[j]}: expected a span lo < hi (a covariate the library "
                f"does not vary cannot be learnt), got [{lo[j]:g}, {hi[j]:g}]")
        if isinstance(self.degree, bool) or not isinstance(self.degree, (int, np.integer)) \
                or not 1 <= int(self.degree) <= 4:
            raise ValueError(f"covariates.degree: expected an integer in [1, 4], got "
                             f"{self.degree!r}")
        opt = tuple(str(n) for n in self.optional)
        if any(n not in names for n in opt):
            raise ValueError(f"covariates.optional: expected names among {list(names)}, "
                             f"got {list(opt)}")
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "lo", tuple(float(v) for v in lo))
        object.__setattr__(self, "hi", tuple(float(v) for v in hi))
        object.__setattr__(self, "degree", int(self.degree))
        object.__setattr__(self, "optional", opt)

    @classmethod
    def spanning(cls, names, values, degree: int = 2, optional=()) -> CovariateSpec:
        """The spec whose span is the min / max of ``values`` (T, len(names)): the
        library's."""
        v = np.asarray(values, np.float64)
        if v.ndim != 2 or v.shape[1] != len(tuple(names)):
            raise ValueError(f"values: expected shape (tissues, {len(tuple(names))}), got "
                             f"{v.shape}")
        return cls(tuple(names), tuple(v.min(0)), tuple(v.max(0)), degree, tuple(optional))

    @property
    def n_basis(self) -> int:
        return len(self.names) * self.degree

    @property
    def basis_degrees(self) -> np.ndarray:
        """Legendre degree of each basis column, shape (n_basis,)."""
        return np.tile(np.arange(1, self.degree + 1), len(self.names))

    def scaled(self, values) -> np.ndarray:
        """u = 2 (c - lo) / (hi - lo) - 1 of ``values`` (..., n_cov)."""
        v = np.asarray(values, np.float64)
        lo, hi = np.asarray(self.lo), np.asarray(self.hi)
        return 2.0 * (v - lo) / (hi - lo) - 1.0

    def basis(self, values) -> np.ndarray:
        """B(c) of the module docstring, shape (..., n_basis) (numpy float64)."""
        u = self.scaled(values)
        p = np.polynomial.legendre.legvander(u, self.degree)[..., 1:]  # (..., n_cov, q)
        return p.reshape((*u.shape[:-1], self.n_basis))

    def as_array(self, covariates: dict, where: str = "covariates",
                 check_span: bool = True, extrapolate: bool = False) -> np.ndarray:
        """The covariates of one tissue as an array in :attr:`names` order.

        Args:
            covariates: name -> value; a missing *optional* one (or None) is NaN.
            where: what to name in errors and warnings.
            check_span: warn outside the span, refuse beyond :data:`MAX_EXTRAPOLATION`.
            extrapolate: warn instead of refusing beyond it (the caller's explicit choice).

        Raises:
            ValueError: a required covariate missing, a value not finite.
        """
        if not isinstance(covariates, dict):
            raise TypeError(f"{where}: expected a dict of covariates, got "
                            f"{type(covariates).__name__}")
        out = np.full(len(self.names), np.nan)
        for j, n in enumerate(self.names):
            v = covariates.get(n)
            if v is None:
                if n in self.optional:
                    continue
                raise ValueError(
                    f"{where}.{n}: the model needs the {COVARIATES[n]}; it is missing")
            v = float(v)
            if not math.isfinite(v):
                raise ValueError(f"{where}.{n}: expected a finite value, got {v}")
            out[j] = v
        if check_span:
            self.check_span(out, where, extrapolate)
        return out

    def check_span(self, values, where: str = "covariates", extrapolate: bool = False) -> None:
        """Warn (:class:`CovariateSpanWarning`) for values outside the span, refuse
        (``ValueError``) those beyond :data:`MAX_EXTRAPOLATION` of it unless
        ``extrapolate``; NaN is skipped."""
        v = np.asarray(values, np.float64)
        for j, n in enumerate(self.names):
            x, lo, hi = v[..., j], self.lo[j], self.hi[j]
            x = x[np.isfinite(x)]
            if x.size == 0:
                continue
            span = hi - lo
            worst = float(np.max(np.maximum(lo - x, x - hi)))
            if worst > MAX_EXTRAPOLATION * span + 1e-9 and not extrapolate:
                raise ValueError(
                    f"{where}.{n}: {x.ravel()[np.argmax(np.maximum(lo - x, x - hi))]:g} is "
                    f"{worst:g} outside the library's span [{lo:g}, {hi:g}], more than "
                    f"{MAX_EXTRAPOLATION:g} of the span: the covariate model does not "
                    f"extrapolate that far (calibrate a few sweeps and transfer instead, "
                    f"or ask for it: extrapolate=True, jaxpalp transfer --extrapolate)")
            if worst > 1e-9:
                warnings.warn(
                    f"{where}.{n}: outside the library's span [{lo:g}, {hi:g}] by {worst:g}; "
                    f"the covariate model extrapolates", CovariateSpanWarning, stacklevel=3)

    def to_dict(self) -> dict:
        return {"names": list(self.names), "lo": list(self.lo), "hi": list(self.hi),
                "degree": self.degree, "optional": list(self.optional)}

    @classmethod
    def from_dict(cls, d: dict, where: str = "covariates") -> CovariateSpec:
        try:
            return cls(tuple(d["names"]), tuple(d["lo"]), tuple(d["hi"]), int(d["degree"]),
                       tuple(d.get("optional", ())))
        except KeyError as e:
            raise ValueError(f"{where}: missing field {e}") from e


def phi_mean(intercept: Float[Array, "... 7"], weights: Float[Array, "... n_basis 7"],
             basis: Float[Array, "... n_basis"]) -> Float[Array, "... 7"]:
    """b + B(c) W: the covariates' part of the tissue parameters (broadcast batch dims)."""
    return intercept + jnp.einsum("...i,...ip->...p", basis, weights)


def covariate_model(
    x: Design,
    tissue: Int[Array, " n"],
    weight: Float[Array, " n"],
    prominence_n: Float[Array, " n"] | None = None,
    *,
    spec: MixtureSpec,
    n_tissues: int,
    basis: Float[Array, "T n_basis"],
    degree_scale: Float[Array, " n_basis"],
    shape_loc: Float[Array, " n_params"],
    shape_scale: Float[Array, " n_params"],
    hyper_scale: Float[Array, " 7"],
    site_group: Int[Array, " n"] | None = None,
    site_sigma: Float[Array, " n"] | None = None,
) -> None:
    """The NumPyro model of the module docstring (one direction, T tissues).

    Args:
        x: design of the rows of every tissue (:func:`models.mixture.design`, the pooled
            shape's spec).
        tissue: tissue index of each row in [0, T), shape (n,).
        weight: 1 for a real row, 0 for padding, shape (n,).
        prominence_n: observed F (N), shape (n,), or None for the prior predictive.
        spec: the shared shape's mixture spec (static).
        n_tissues: T (static).
        basis: B(c_t) of every tissue, shape (T, n_basis) (:meth:`CovariateSpec.basis`).
        degree_scale: rho^(deg - 1) of each basis column, shape (n_basis,).
        shape_loc, shape_scale: prior of the shared shape ``theta``.
        hyper_scale: s, the unit of each tissue parameter, shape (7,).
        site_group, site_sigma: the rows' sweep lines and the sd of each row's log site
            factor (:func:`models.site.grouped_log_lik`: the rows of one line share a
            factor, integrated out); None: every row independent.
    """
    n_theta, n_b = shape_loc.shape[-1], basis.shape[-1]
    e = numpyro.sample("shape_z", dist.Normal(0.0, 1.0).expand([n_theta]).to_event(1))
    theta = numpyro.deterministic("theta", shape_loc + shape_scale * e)
    m = numpyro.sample("cov_b_z", dist.Normal(0.0, 1.0).expand([N_TISSUE]).to_event(1))
    b = numpyro.deterministic("cov_intercept", hyper_scale * m)
    hw = numpyro.sample("cov_omega_h", dist.HalfNormal(1.0).expand([N_TISSUE]).to_event(1))
    w = numpyro.sample("cov_w_z", dist.Normal(0.0, 1.0).expand([n_b, N_TISSUE]).to_event(2))
    weights = numpyro.deterministic(
        "cov_weights", (hyper_scale * hw)[None, :] * degree_scale[:, None] * w)
    h = numpyro.sample("tau_h", dist.HalfNormal(1.0).expand([N_TISSUE]).to_event(1))
    tau = numpyro.deterministic("tau", hyper_scale * h)
    with numpyro.plate("tissue", n_tissues):
        z = numpyro.sample("z", dist.Normal(0.0, 1.0).expand([N_TISSUE]).to_event(1))
    phi = numpyro.deterministic("phi", phi_mean(b, weights, basis) + tau * z)
    mix = tissue_distribution(theta, phi, tissue, x, spec)
    if prominence_n is None:
        with numpyro.plate("obs", tissue.shape[0]):
            numpyro.sample("F", mix)
        return
    if site_group is None:
        numpyro.factor("F", jnp.sum(weight * mix.log_prob(prominence_n)))
    else:
        numpyro.factor("F", grouped_log_lik(mix, prominence_n, weight, site_group,
                                            site_sigma))
