"""NUTS (NumPyro HMC) of the likelihood mixtures: full posterior draws, several chains.

One run per direction on the same model as :mod:`fitting.svi`, by the one inference
runner's NUTS (:mod:`fitting.inference`).

Default start (``init="laplace"``): the posterior mode theta* by Newton's method (exact
Hessian, trust region, from the prior mean; ~50 iterations) and the Laplace covariance
Sigma = H(theta*)^-1. NUTS then samples the *whitened* coordinates z, with
theta = theta* + L z (L L^T = Sigma), so the metric is fixed before warm-up and warm-up
only tunes the step size (``adapt_mass=False``); chains start at independent z ~ N(0, I),
dispersed like the posterior, so that R-hat can still see a chain that did not mix. The
posterior's scales span four decades (Laplace sds 0.01 .. 2.2 on the key-0 campaign) and a
mass matrix adapted from a few hundred warm-up draws was worse than the Laplace one
(longitudinal, 3 components, 4 chains x 300 warm-up: 175-220 leapfrog steps per draw and
R-hat 1.73, against 31 steps with the fixed Laplace metric). theta* and L enter as data, so
the sampler is compiled once per model structure (``jit_model_args=True``) and shared by
both directions and later fits.

Components: NUTS defaults to 2 (SVI: 3). With 3, the extra components' weights, scale
gaps and shifts trade off along curved ridges (a third no-nodule component, weight
between e^-2.4 and e^-0.3, whose location is set by its prior alone laterally; the
longitudinal main scale against the first extra weight): 4 chains x 150 + 250 gave R-hat
1.26 / 1.24 and a bulk ESS of 13 / 14, where 2 components gave 1.04 / 1.02 and 164 / 747
at 31 / 14 leapfrog steps per draw (key-0 campaign).

Mode search: the Newton search from the prior mean can stop at a local mode. On the
key-0 lateral rows it stopped at a log joint of 2552 while the posterior's mass sits about
a mode at 2589; chains whitened about the lower mode drifted toward the higher one with
the wrong metric (R-hat 1.8, 866 divergences of 4000 draws). So up to ``mode_rounds``
pilot runs (whitened NUTS about the current mode, 100 warm-up + 50 draws per chain) follow
the first search, each with Newton from every chain's best draw; the highest mode found
replaces the current one when it is higher by more than 1 nat, else the search stops.
There the same runs gave R-hat 1.005 and no divergence (``meta["fit_info"]`` reports
``mode_rounds``, the number of pilots that moved the mode, and ``log_joint``). The default
allows 4 rounds: on a second campaign (key 1) the longitudinal search needed more than 2
(R-hat 1.58 after 2 rounds, 1.007 after 4, 221 s in all); the search stops at the first
round that finds nothing higher, so on key 0 it costs what 2 rounds did.

Draws: 1000 per chain by default. With 500, the largest R-hat over the ~70 coordinates
was 1.015 at a bulk ESS of 1400 (key-0 lateral), which is sampling noise of R-hat at that
size rather than a chain that did not mix; 1000 gave 1.005 for little more time (compiling
and the mode search dominate).

``init="svi"`` (independent draws of a mean-field SVI fit) and ``init="prior"`` (prior mean
plus jitter) keep the plain parametrisation and adapt a mass matrix in warm-up.
"""

from __future__ import annotations

import functools
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import numpyro
import numpyro.distributions as dist
import scipy.optimize

from jaxpalp.grid import Grid
from models.calibration import Calibration
from models.fitted import DirectionFit, FittedModel
from models.mixture import (
    DEFAULT_FAMILY,
    MixtureSpec,
    calibration_distribution,
    likelihood_model,
    n_params,
    pack,
    prior,
    unpack,
)

from ._prepare import Problem, interactive, problems, provenance, structure_of
from .config import CHAIN_METHODS, FIT_NUTS, FIT_SVI, NUTSConfig
from .inference import nuts_sampler, run_nuts
from .svi import fit_direction

__all__ = ["CHAIN_METHODS", "INITS", "fit_nuts", "laplace", "whitened_model"]


INITS = ("laplace", "svi", "prior")


def _log_joint(theta, x, f, structure: MixtureSpec):
    """log p(theta) + log p(F | theta) of one direction (up to a constant), pure JAX."""
    m, sd = (jnp.asarray(a, theta.dtype) for a in prior(structure))
    lp = dist.Normal(m, sd).log_prob(theta).sum()
    return lp + calibration_distribution(unpack(theta, structure), x, structure).log_prob(f).sum()


def whitened_model(x, f, shift, chol, *, spec: MixtureSpec) -> None:
    """:func:`models.mixture.likelihood_model` in whitened coordinates z,
    theta = shift + chol @ z (a constant Jacobian), with site ``z`` (flat prior; the
    model's prior on theta enters as a factor)."""
    z = numpyro.sample(
        "z", dist.ImproperUniform(dist.constraints.real_vector, (), (shift.shape[0],))
    )
    numpyro.factor("log_joint", _log_joint(shift + chol @ z, x, f, spec))


@functools.lru_cache(maxsize=8)
def _newton_fns(structure: MixtureSpec):
    def neg(theta, x, f):
        return -_log_joint(theta, x, f, structure)

    return jax.jit(jax.value_and_grad(neg)), jax.jit(jax.hessian(neg))


def laplace(
    prob: Problem, *, max_iter: int = 300, start: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, dict]:
    """Posterior mode and Laplace covariance of one direction's problem.

    Newton's method with the exact Hessian (SciPy's ``trust-exact``) from the prior mean;
    the gradient is evaluated in the model's dtype (float32), so the last iterations stop
    at its precision ("bad approximation"), with the gradient norm ~1e-3 at the mode.

    Args:
        prob: one direction's problem.
        max_iter: Newton iterations at most.
        start: where the search starts (default: the prior mean).

    Returns:
        (mode, covariance, info): theta*, shape (p,); H(theta*)^-1, shape (p, p) (the
        Hessian's eigenvalues floored at 1e-6 of the largest, should the mode be flat in
        some direction); info with ``iterations``, ``grad_norm``, ``min_eigenvalue``,
        ``log_joint`` (at theta*, up to a constant).
    """
    structure = structure_of(prob.spec)
    vg, hess = _newton_fns(structure)
    dtype = jnp.asarray(prob.f).dtype

    def fun(t):
        v, g = vg(jnp.asarray(t, dtype), prob.x, prob.f)
        return float(v), np.asarray(g, np.float64)

    def hes(t):
        return np.asarray(hess(jnp.asarray(t, dtype), prob.x, prob.f), np.float64)

    start = np.asarray(prior(structure)[0] if start is None else start, np.float64)
    res = scipy.optimize.minimize(fun, start, jac=True, hess=hes, method="trust-exact",
                                  options={"maxiter": int(max_iter), "gtol": 1e-3})
    if not np.all(np.isfinite(res.x)) or not np.isfinite(res.fun):
        raise FloatingPointError(
            f"{prob.direction}: the posterior mode search diverged (log density {-res.fun}); "
            f"try init='svi'"
        )
    h = hes(res.x)
    w, v = np.linalg.eigh(0.5 * (h + h.T))
    w_floor = np.maximum(w, 1e-6 * w[-1])
    cov = (v / w_floor) @ v.T
    info = {"iterations": int(res.nit), "grad_norm": float(np.linalg.norm(res.jac)),
            "min_eigenvalue": float(w[0]), "log_joint": float(-res.fun)}
    return res.x, 0.5 * (cov + cov.T), info


def _explored_mode(prob: Problem, structure: MixtureSpec, nuts: NUTSConfig, key,
                   rounds: int):
    """Newton's mode from the prior mean, then up to ``rounds`` pilot runs (short whitened
    NUTS about the current mode, 100 + 50 draws per chain) each followed by Newton from
    the pilot's best draw; keeps the highest mode (module docstring, "Mode search")."""
    mode, cov, info = laplace(prob)
    info["mode_rounds"] = 0
    dtype = jnp.asarray(prob.f).dtype
    for r in range(rounds):
        pilot = _sampler(structure, nuts.replace(num_warmup=100, num_samples=50), False,
                         False, True, False)
        chol = np.linalg.cholesky(cov)
        k_z, k_run = jax.random.split(jax.random.fold_in(key, 100 + r))
        num_chains = nuts.num_chains
        z0 = jax.random.normal(k_z, (num_chains, mode.shape[0]), dtype)
        res = run_nuts(pilot, (prob.x, prob.f, jnp.asarray(mode, dtype),
                               jnp.asarray(chol, dtype)), k_run, sites=("z",),
                       init_params={"z": z0 if num_chains > 1 else z0[0]},
                       extra_fields=("potential_energy",))
        z, pe = res.draws["z"], res.extra["potential_energy"]
        z, pe = z.reshape(-1, *z.shape[-2:]), pe.reshape(-1, pe.shape[-1])
        found = [laplace(prob, start=mode + chol @ zc[int(np.nanargmin(ec))])
                 for zc, ec in zip(z, pe, strict=True)]  # Newton from each chain's best draw
        new_mode, new_cov, new_info = max(found, key=lambda m: m[2]["log_joint"])
        if not new_info["log_joint"] > info["log_joint"] + 1.0:
            break  # the pilot found no higher mode
        mode, cov = new_mode, new_cov
        info = new_info | {"mode_rounds": r + 1}
    return mode, cov, info


@functools.lru_cache(maxsize=8)
def _sampler(
    structure: MixtureSpec, nuts: NUTSConfig, dense_mass: bool, progress: bool,
    whitened: bool = False, adapt_mass: bool = True,
):
    """The cached sampler (:func:`fitting.inference.nuts_sampler`) of one structure."""
    if whitened:
        model = functools.partial(whitened_model, spec=structure)
    else:
        def model(x, f=None):
            likelihood_model(x, f, spec=structure)

    return nuts_sampler(model, nuts, dense_mass=dense_mass, adapt_mass=adapt_mass,
                        progress=progress)


class _Start(NamedTuple):
    """Where one direction's chains start: the model's arguments, the sampled site, the
    chains' starting values, and how to map the site's draws back to theta."""

    args: tuple
    site: str
    start: jax.Array
    to_theta: object
    info: dict


def _laplace_start(prob: Problem, structure: MixtureSpec, key, cfg: dict) -> _Start:
    """Whitened sampling about the explored mode: z ~ N(0, I) starts, theta = mode + L z."""
    t0 = time.perf_counter()
    mode, cov, info = _explored_mode(prob, structure, cfg["nuts"], key, cfg["mode_rounds"])
    dtype = jnp.asarray(prob.f).dtype
    chol = np.linalg.cholesky(cov)
    start = jax.random.normal(jax.random.fold_in(key, 1),
                              (cfg["nuts"].num_chains, n_params(structure)), dtype)
    args = (prob.x, prob.f, jnp.asarray(mode, dtype), jnp.asarray(chol, dtype))
    mode64, chol64 = np.asarray(mode, np.float64), np.asarray(args[3], np.float64)
    info["mode_search_s"] = time.perf_counter() - t0
    return _Start(args, "z", start, lambda z: mode64 + z @ chol64.T, info)


def _plain_start(prob: Problem, key, cfg: dict) -> _Start:
    """Plain theta: starts at independent draws of a mean-field SVI fit ("svi") or at the
    prior mean plus N(0, init_jitter^2) ("prior")."""
    n_chains = cfg["nuts"].num_chains
    if cfg["init"] == "svi":  # fit_svi's defaults, one draw per chain
        svi_fit, _ = fit_direction(prob, key, FIT_SVI.replace(num_draws=n_chains))
        start = jnp.asarray(pack(svi_fit.flat_draws(), prob.spec))
    else:
        m0 = jnp.asarray(prior(prob.spec)[0])
        start = m0 + cfg["init_jitter"] * jax.random.normal(key, (n_chains, m0.shape[0]))
    return _Start((prob.x, prob.f), "theta", start, lambda t: t, {})


def _sample_direction(prob: Problem, key, cfg: dict) -> tuple[DirectionFit, dict]:
    """One direction: its chains' starts, the NUTS run, the draws as a DirectionFit."""
    t0 = time.perf_counter()
    structure = structure_of(prob.spec)
    whitened = cfg["init"] == "laplace"
    mcmc = _sampler(structure, cfg["nuts"], cfg["dense"], cfg["progress"], whitened,
                    cfg["adapt"])
    k_init, k_run = jax.random.split(key)
    st = (_laplace_start(prob, structure, k_init, cfg) if whitened
          else _plain_start(prob, k_init, cfg))
    start = st.start[0] if cfg["nuts"].num_chains == 1 else st.start
    res = run_nuts(mcmc, st.args, k_run, sites=(st.site,), init_params={st.site: start})
    theta = st.to_theta(res.draws[st.site])
    info = {"init": cfg["init"], **res.info, "n_obs": int(prob.f.shape[0]),
            "seconds": time.perf_counter() - t0, **st.info}
    return DirectionFit(prob.spec, unpack(theta, prob.spec), prob.n_obs), info


def fit_nuts(
    calibration: Calibration,
    *,
    family: str | dict[str, str] = DEFAULT_FAMILY,
    n_components: int = 2,
    depth_degree: int = 3,
    stiffness_degree: int = 3,
    nuts: NUTSConfig = FIT_NUTS,
    dense_mass: bool | None = None,
    adapt_mass: bool | None = None,
    init: str = "laplace",
    init_jitter: float = 0.1,
    mode_rounds: int = 4,
    seed: int = 0,
    progress: bool | None = None,
    directions: tuple[str, ...] | None = None,
    grid: Grid | None = None,
    name: str = "",
    description: str = "",
) -> FittedModel:
    """Sample the posterior of the mixture of :mod:`models.mixture` by NUTS, per direction.

    Args:
        calibration: validated calibration rows (``fitting.data``).
        family, n_components, depth_degree, stiffness_degree: the model (see
            :func:`fitting.fit_svi`; 2 components by default here, module docstring).
        nuts: the sampler's settings (:class:`fitting.config.NUTSConfig`); default
            :data:`fitting.config.FIT_NUTS`: 4 chains (sequential: one CPU device) x
            (200 warm-up, which tunes the step size only with the Laplace start, + 1000
            draws), tree depth <= 8.
        dense_mass: a dense mass matrix (default with ``init`` "svi" / "prior": the
            Legendre coefficients and the mixture parameters are correlated a posteriori);
            default False with "laplace", whose whitening already holds the correlations.
        adapt_mass: adapt the mass matrix in warm-up (default: not with "laplace", yes
            otherwise).
        init: chain starts: "laplace" (default): whitened sampling about the posterior
            mode (module docstring), chains at independent Laplace draws; "svi":
            independent draws of a mean-field SVI fit (:func:`fitting.fit_svi`); "prior":
            the prior mean plus N(0, init_jitter^2).
        init_jitter: sd of the start perturbation for ``init="prior"``.
        mode_rounds: with "laplace", pilot runs that look for a higher mode than the
            first Newton search found (module docstring, "Mode search"); 0: none.
        seed: PRNG seed.
        progress: progress bars (default: when stderr is a terminal).
        directions, grid, name, description: as for :func:`fitting.fit_svi`.

    Returns:
        A :class:`models.FittedModel` (method "nuts") with draws (chain, draw, ...);
        ``meta["fit_info"]`` has the divergence count, mean leapfrog steps per draw and
        the seconds spent per direction (and the mode search's, with "laplace").
    """
    if init not in INITS:
        raise ValueError(f"init: expected one of {INITS}, got {init!r}")
    if not isinstance(nuts, NUTSConfig):
        raise TypeError(f"nuts: expected a fitting.config.NUTSConfig, got "
                        f"{type(nuts).__name__}")
    probs = problems(
        calibration, family=family, n_components=n_components, depth_degree=depth_degree,
        stiffness_degree=stiffness_degree, directions=directions,
    )
    whitened = init == "laplace"
    cfg = {
        "init": init, "nuts": nuts,
        "dense": (not whitened) if dense_mass is None else bool(dense_mass),
        "adapt": (not whitened) if adapt_mass is None else bool(adapt_mass),
        "init_jitter": float(init_jitter), "mode_rounds": int(mode_rounds),
        "progress": interactive(progress),
    }
    key = jax.random.PRNGKey(seed)
    fits, info = {}, {}
    for i, prob in enumerate(probs):
        fits[prob.direction], info[prob.direction] = _sample_direction(
            prob, jax.random.fold_in(key, i), cfg)
    meta = provenance(calibration, name=name, description=description, fit_info=info)
    return FittedModel(fits, "nuts", grid or Grid.paper(), meta)
