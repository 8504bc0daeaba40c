"""The peak-width term of the longitudinal likelihood as a NumPyro random-effects model,
and its document in a likelihood model's ``fit_info``.

Data: a sites x repeats campaign (``jaxpalp calibrate --protocol sites:S,R``) with each
sweep's peak width W (``peak_width_mm``) and prominence F. A line (one site, one nodule
condition) is swept at every stiffness k, ``R`` times each. The model, on log W::

    u_l ~ N(0, tau_c^2)                                 one per line, shared by its sweeps
    log W[l, k, r] ~ N(m[c, k] + gamma_c dF_l + u_l, omega_k^2)   c = the line's condition

with dF_l the line's measured deviation of log F: the mean over the line's sweeps of log F
minus the likelihood model's curve at site node 0 (``fitting.width.log_f_reference``; the
mean of the campaign's lines where no model is given), the part of the width's line error
that the prominence's site factor explains. Measured from the model's curve, m is the mean
log W at the model's z = 0, whatever sweeps that curve was fitted on. The width's share of
the site factor gamma_c and the line sd tau_c are per condition: they can change with depth
(docs/equations.md, "Peak width"). They are partially pooled, gamma_c ~ N(gamma_0,
s_gamma^2) and log tau_c ~ N(log tau_0, s_tau^2), so that a campaign of few lines borrows
from its other conditions. Weakly informative priors; NUTS with gamma_c and the line
effects centred (a condition's lines pin its gamma, and a line's sweeps its effect, far
tighter than their spreads do) and log tau_c non-centred (``fitting.width.fit_width``).

On the controller's grid (:class:`jaxpalp.width.WidthEffect`): m interpolated in depth
between the conditions by a monotone cubic (``scipy.interpolate.PchipInterpolator``, per
fitted stiffness, then linear in stiffness), and the site node z of :mod:`jaxpalp.site`
standing for dF / sigma_cell: the width's shift at node z is gamma sigma_cell z (with a
moved curve's uncertainty in the belief's factor, gamma times the factor's sd:
:meth:`WidthFit.width_effect`), with gamma and tau linear in depth between the conditions.

Document: schema ``jaxpalp.peak_width`` v2 (docs/formats.md; a v1 document, one gamma and
one tau for every condition, is read as such), in ``fit_info["peak_width"]``
(:func:`width_fit_of`, :func:`with_width_fit`).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field

import jax.numpy as jnp
import numpy as np
import numpyro
import numpyro.distributions as dist

from jaxpalp.jsonio import read_json
from jaxpalp.width import WidthEffect

from .fit_info import block_of, check_axes, read_document, with_block

SCHEMA = "jaxpalp.peak_width"
SCHEMA_VERSION = 2
#: Versions :func:`width_fit_from_dict` reads (v1: scalar gamma and line_sd).
READ_VERSIONS = (1, 2)
#: Where a likelihood model keeps its peak-width term (``fit_info``).
FIT_INFO_KEY = "peak_width"
#: Prior medians of the line sd and the within-line sd of log W.
LINE_SD_PRIOR_MEDIAN = 0.02
WITHIN_SD_PRIOR_MEDIAN = 0.01
#: Prior scales of the conditions' spread of gamma (half-normal) and of log tau.
GAMMA_SPREAD_PRIOR, LOG_LINE_SD_SPREAD_PRIOR = 0.3, 0.5


def width_model(log_w, valid, condition_of_line, delta_f, *, n_conditions: int,
                n_stiffness: int):
    """The NumPyro model of the module docstring.

    Args:
        log_w: log W (log mm), (n_lines, n_stiffness, n_repeats); any value where not
            ``valid``.
        valid: which entries are observed, same shape.
        condition_of_line: each line's condition index, (n_lines,).
        delta_f: each line's deviation of log F, (n_lines,).
    """
    n_lines = log_w.shape[0]
    centre = jnp.sum(jnp.where(valid, log_w, 0.0)) / jnp.maximum(jnp.sum(valid), 1)
    mean = numpyro.sample("mean", dist.Normal(centre, 1.0).expand([n_conditions, n_stiffness])
                          .to_event(2))
    # per condition, partially pooled: the share of the site factor (centred: a condition's
    # lines pin it; non-centred, NUTS ran at its tree-depth cap on a 16-line design) and
    # the line residual's sd (non-centred)
    g0 = numpyro.sample("gamma_0", dist.Normal(0.0, 1.0))
    g_spread = numpyro.sample("gamma_spread", dist.HalfNormal(GAMMA_SPREAD_PRIOR))
    t0 = numpyro.sample("line_sd_0", dist.LogNormal(np.log(LINE_SD_PRIOR_MEDIAN), 1.0))
    t_spread = numpyro.sample("line_sd_spread", dist.HalfNormal(LOG_LINE_SD_SPREAD_PRIOR))
    with numpyro.plate("condition", n_conditions):
        gamma = numpyro.sample("gamma", dist.Normal(g0, g_spread))
        tau = numpyro.deterministic(
            "line_sd", t0 * jnp.exp(t_spread * numpyro.sample("line_sd_z", dist.Normal(0.0, 1.0))))
    omega = numpyro.sample("within_sd", dist.LogNormal(np.log(WITHIN_SD_PRIOR_MEDIAN), 1.0)
                           .expand([n_stiffness]).to_event(1))
    c = condition_of_line
    with numpyro.plate("line", n_lines):
        # centred: a line's sweeps pin its u far tighter than tau does
        u = numpyro.sample("u", dist.Normal(0.0, tau[c]))
    loc = mean[c] + (gamma[c] * delta_f + u)[:, None]
    numpyro.sample("obs", dist.Normal(loc[..., None], omega[None, :, None])
                   .mask(valid).to_event(3), obs=jnp.where(valid, log_w, 0.0))


@dataclass(frozen=True)
class WidthFit:
    """A fitted peak-width term of longitudinal sweeps (module docstring).

    Attributes:
        depths_mm: the nodule conditions' depths (mm), increasing, (n_conditions,).
        stiffnesses: the fitted stiffness levels (Nm/rad), increasing, (n_stiffness,).
        mean: posterior mean of m, the mean log W per (condition, stiffness).
        gamma: posterior mean of gamma per condition, (n_conditions,) (a scalar is taken
            for every condition).
        line_sd: tau per condition, the sd of the line's own residual (the root of its
            posterior mean square), (n_conditions,) (a scalar: every condition).
        within_sd: posterior mean of omega per stiffness.
        meta: provenance (design, sampler diagnostics).
        shift_var: per condition, the variance of the mean log W that the model's
            posterior leaves beyond gamma times its curve's error (the term is anchored on
            that curve; a fit's from its lines, a transfer's from its few sweeps), shared by
            a session's sweeps as the line's residual is, or None (0): on a grid the line
            residual's sd is sqrt(tau^2 + shift_var) per cell (:meth:`width_effect`).
    """

    depths_mm: np.ndarray
    stiffnesses: np.ndarray
    mean: np.ndarray
    gamma: np.ndarray
    line_sd: np.ndarray
    within_sd: np.ndarray
    meta: dict = field(default_factory=dict)
    shift_var: np.ndarray | None = None

    def __post_init__(self):
        d, k = check_axes("WidthFit", self.depths_mm, self.stiffnesses)
        m = np.asarray(self.mean, float)
        if m.shape != (d.size, k.size) or not np.all(np.isfinite(m)):
            raise ValueError(f"WidthFit.mean: expected finite values of shape "
                             f"{(d.size, k.size)} (condition, stiffness), got {m.shape}")
        om = np.asarray(self.within_sd, float)
        if om.shape != (k.size,):
            raise ValueError(f"WidthFit.within_sd: expected shape ({k.size},), got {om.shape}")
        for name in ("gamma", "line_sd"):  # one per condition; a scalar for every one
            v = np.asarray(getattr(self, name), float)
            if v.shape not in ((), (d.size,)):
                raise ValueError(f"WidthFit.{name}: expected a scalar or shape ({d.size},) "
                                 f"(one per condition), got {v.shape}")
            object.__setattr__(self, name, np.broadcast_to(v, (d.size,)).copy())
        for name, v in (("within_sd", om), ("line_sd", self.line_sd)):
            if not np.all(np.isfinite(v) & (v > 0)):
                raise ValueError(f"WidthFit.{name}: expected finite values > 0, got "
                                 f"{v.tolist()}")
        if not np.all(np.isfinite(self.gamma)):
            raise ValueError(f"WidthFit.gamma: expected finite values, got "
                             f"{self.gamma.tolist()}")
        if self.shift_var is not None:
            v = np.asarray(self.shift_var, float)
            if v.shape != (d.size,) or not np.all(np.isfinite(v) & (v >= 0)):
                raise ValueError(f"WidthFit.shift_var: expected {d.size} finite values >= 0 "
                                 "(one per condition) or None")

    def _in_k(self, stiffnesses, per_k: np.ndarray) -> np.ndarray:
        """Values at the fitted stiffnesses (last axis) at ``stiffnesses``: linear between
        them, constant beyond; the stiffness axis first."""
        ks = np.asarray(self.stiffnesses, float)
        q = np.asarray(stiffnesses, float)
        flat = per_k.reshape(-1, ks.size)
        return np.stack([np.interp(q, ks, row) for row in flat], 1).reshape(
            (q.size,) + per_k.shape[:-1])

    def loc_on(self, depths_mm, stiffnesses) -> np.ndarray:
        """m per (stiffness, cell) of a grid, the no-nodule cell last (0: not used)."""
        from scipy.interpolate import PchipInterpolator

        d = np.asarray(self.depths_mm, float)
        q = np.asarray(depths_mm, float)
        m = np.asarray(self.mean, float)
        if d.size == 1:
            per_k = np.repeat(m, q.size, axis=0)
        else:
            per_k = PchipInterpolator(d, m, axis=0, extrapolate=False)(np.clip(q, d[0], d[-1]))
        loc = self._in_k(stiffnesses, per_k)  # (K, n_depth)
        return np.concatenate([loc, np.zeros((loc.shape[0], 1))], 1)

    def gamma_on(self, depths_mm) -> np.ndarray:
        """gamma at ``depths_mm``: linear in depth between the conditions, constant beyond."""
        return np.interp(np.asarray(depths_mm, float), np.asarray(self.depths_mm, float),
                         self.gamma)

    def tau_on(self, depths_mm) -> np.ndarray:
        """tau at ``depths_mm``: log-linear in depth between the conditions, constant
        beyond."""
        return np.exp(np.interp(np.asarray(depths_mm, float),
                                np.asarray(self.depths_mm, float), np.log(self.line_sd)))

    def line_sd_on(self, depths_mm) -> np.ndarray:
        """The line residual's sd per cell of a depth grid, sqrt(tau^2 + shift_var) with
        tau (:meth:`tau_on`) and ``shift_var`` (linear) in depth between the conditions,
        constant beyond; the no-nodule cell last (the deepest condition's: not used)."""
        q = np.asarray(depths_mm, float)
        v = (np.zeros(q.shape) if self.shift_var is None else
             np.interp(q, np.asarray(self.depths_mm, float), np.asarray(self.shift_var, float)))
        return np.append(np.sqrt(self.tau_on(q) ** 2 + v), float(self.line_sd[-1]))

    def width_effect(self, site, depths_mm, stiffnesses, dtype=jnp.float32) -> WidthEffect:
        """The controller's :class:`jaxpalp.width.WidthEffect` on a grid of ``depths_mm`` x
        ``stiffnesses``, on the nodes of the site effect ``site`` (a ``models.SiteFit``,
        the one the belief carries).

        The width's share of the belief's shared factor is gamma (:meth:`gamma_on`) times
        that factor's sd per cell, sqrt(sigma^2 + curve_var) (``SiteFit.shared_sigma_on``;
        the no-nodule cell's slope is 0: its width row is not used). Every width term
        is anchored on its model's curve (``fitting.width.log_f_reference``: each line's dF
        measured from it), so where that curve is off by e, the term's mean log W is off by
        gamma e: a curve error lies along the site factor in F and W together, as a line's
        factor does, and the line residual keeps its full sd, sqrt(tau^2 + shift_var)
        (:meth:`line_sd_on`; ``shift_var``: the mean's uncertainty beyond the curve's).
        """
        if not callable(getattr(site, "shared_sigma_on", None)):
            raise ValueError(f"site: expected the belief's site effect (a models.SiteFit), got "
                             f"{type(site).__name__}")
        shared = np.asarray(site.shared_sigma_on(depths_mm), float)
        loc = self.loc_on(depths_mm, stiffnesses)
        gamma = np.append(self.gamma_on(depths_mm), 0.0)
        slope = np.broadcast_to((gamma * shared)[None, :], loc.shape)
        om = self._in_k(stiffnesses, np.asarray(self.within_sd, float)).ravel()
        return WidthEffect(jnp.asarray(loc, dtype), jnp.asarray(slope, dtype),
                           jnp.asarray(om, dtype), jnp.asarray(self.line_sd_on(depths_mm), dtype))


def width_fit_to_dict(fit: WidthFit) -> dict:
    """The JSON document of a :class:`WidthFit` (schema ``jaxpalp.peak_width`` v2)."""
    return {"schema": SCHEMA, "schema_version": SCHEMA_VERSION,
            "depths_mm": [float(v) for v in fit.depths_mm],
            "stiffnesses_nm_per_rad": [float(v) for v in fit.stiffnesses],
            "mean_log_mm": np.asarray(fit.mean, float).tolist(),
            "gamma": [float(v) for v in fit.gamma], "line_sd": [float(v) for v in fit.line_sd],
            "within_sd": [float(v) for v in fit.within_sd], "meta": fit.meta,
            **({} if fit.shift_var is None else {"shift_var": [float(v) for v in fit.shift_var]})}


def width_fit_from_dict(doc, where: str = "peak width") -> WidthFit:
    """The :class:`WidthFit` of a :func:`width_fit_to_dict` document (v2; a v1 document's
    scalar gamma and line_sd hold for every condition).

    Raises:
        ValueError: naming ``where`` and the field, for another schema or version or a
            missing / malformed field.
    """
    version = doc.get("schema_version") if isinstance(doc, dict) else None
    per_condition = float if version == 1 else (lambda v: np.asarray(v, float))

    def build(doc):
        return WidthFit(np.asarray(doc["depths_mm"], float),
                        np.asarray(doc["stiffnesses_nm_per_rad"], float),
                        np.asarray(doc["mean_log_mm"], float), per_condition(doc["gamma"]),
                        per_condition(doc["line_sd"]), np.asarray(doc["within_sd"], float),
                        dict(doc.get("meta", {})),
                        None if doc.get("shift_var") is None else np.asarray(doc["shift_var"],
                                                                             float))

    return read_document(doc, SCHEMA, version if version in READ_VERSIONS else SCHEMA_VERSION,
                         where, build)


def save_width_fit(fit: WidthFit, path: str | os.PathLike) -> None:
    """Write a :class:`WidthFit` as JSON (schema ``jaxpalp.peak_width`` v2)."""
    with open(path, "w") as fh:
        json.dump(width_fit_to_dict(fit), fh, indent=1)
        fh.write("\n")


def load_width_fit(path: str | os.PathLike) -> WidthFit:
    """Read a :func:`save_width_fit` file (ValueError naming the field if malformed)."""
    return width_fit_from_dict(read_json(path), str(path))


def width_fit_of(model, where: str = "model") -> WidthFit | None:
    """The peak-width term a likelihood model carries in its ``fit_info``, or None.

    Raises:
        ValueError: a malformed block (named ``where.fit_info.peak_width``).
    """
    return block_of(model, FIT_INFO_KEY, width_fit_from_dict, where)


def with_width_fit(model, fit: WidthFit | None, how: str = ""):
    """The model with ``fit`` as its peak-width term (None: none), ``how`` recorded in the
    block's ``meta.provenance``."""
    return with_block(model, FIT_INFO_KEY, None if fit is None else width_fit_to_dict(fit), how)
