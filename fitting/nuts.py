"""NUTS (NumPyro HMC) of the likelihood mixtures: full posterior draws, several chains.

One run per direction on the same model as :mod:`fitting.svi`. Chains start at
independent draws of a quick mean-field SVI fit (dispersed starts near the posterior, so
that warm-up is short and R-hat can still see a chain that did not mix), and run ``num_warmup``
adaptation steps (step size and a dense mass matrix) before ``num_samples`` draws.
The sampler object is cached per model structure with ``jit_model_args=True``, so the
second direction and later fits reuse the compiled kernel.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from numpyro.infer import MCMC, NUTS

from jaxpalp.grid import Grid
from models.calibration import Calibration
from models.fitted import DirectionFit, FittedModel
from models.mixture import DEFAULT_FAMILY, MixtureSpec, likelihood_model, pack, prior, unpack

from ._prepare import interactive, problems, provenance, structure_of
from .svi import _fit_one, default_optimizer

CHAIN_METHODS = ("sequential", "vectorized", "parallel")


@functools.lru_cache(maxsize=8)
def _sampler(
    structure: MixtureSpec, num_warmup: int, num_samples: int, num_chains: int,
    chain_method: str, target_accept: float, max_tree_depth: int, dense_mass: bool,
    progress: bool,
) -> MCMC:
    def model(x, f=None):
        likelihood_model(x, f, spec=structure)

    kernel = NUTS(
        model, target_accept_prob=target_accept, max_tree_depth=max_tree_depth,
        dense_mass=dense_mass,
    )
    return MCMC(
        kernel, num_warmup=num_warmup, num_samples=num_samples, num_chains=num_chains,
        chain_method=chain_method, progress_bar=progress, jit_model_args=True,
    )


def fit_nuts(
    calibration: Calibration,
    *,
    family: str | dict[str, str] = DEFAULT_FAMILY,
    n_components: int = 3,
    depth_degree: int = 3,
    stiffness_degree: int = 3,
    num_warmup: int = 500,
    num_samples: int = 500,
    num_chains: int = 4,
    chain_method: str = "sequential",
    target_accept: float = 0.85,
    max_tree_depth: int = 8,
    dense_mass: bool = True,
    init: str = "svi",
    init_jitter: float = 0.1,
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
            :func:`fitting.fit_svi`).
        num_warmup: adaptation steps per chain.
        num_samples: kept draws per chain.
        num_chains: chains (>= 2 for R-hat).
        chain_method: NumPyro's "sequential" (default: one CPU device), "vectorized" or
            "parallel" (needs as many devices).
        target_accept: NUTS target acceptance probability.
        max_tree_depth: NUTS tree-depth cap (2^depth leapfrog steps).
        dense_mass: adapt a dense mass matrix (default): the Legendre coefficients and
            the mixture parameters are correlated a posteriori, and a dense metric cuts
            the leapfrog steps per draw several-fold on this ~40-parameter model.
        init: chain starts: "svi" (default): independent draws of a mean-field SVI fit
            (:func:`fitting.fit_svi`), close to the posterior and dispersed like it, which
            shortens warm-up; "prior": the prior mean plus N(0, init_jitter^2).
        init_jitter: sd of the start perturbation for ``init="prior"``.
        seed: PRNG seed.
        progress: progress bars (default: when stderr is a terminal).
        directions, grid, name, description: as for :func:`fitting.fit_svi`.

    Returns:
        A :class:`models.FittedModel` (method "nuts") with draws (chain, draw, ...);
        ``meta["fit_info"]`` has the divergence count per direction.
    """
    if init not in ("svi", "prior"):
        raise ValueError(f"init: expected 'svi' or 'prior', got {init!r}")
    if chain_method not in CHAIN_METHODS:
        raise ValueError(f"chain_method: expected one of {CHAIN_METHODS}, got {chain_method!r}")
    for name_, v in (("num_warmup", num_warmup), ("num_samples", num_samples),
                     ("num_chains", num_chains)):
        if int(v) < 1:
            raise ValueError(f"{name_}: expected an integer >= 1, got {v!r}")
    probs = problems(
        calibration, family=family, n_components=n_components, depth_degree=depth_degree,
        stiffness_degree=stiffness_degree, directions=directions,
    )
    key = jax.random.PRNGKey(seed)
    fits, info = {}, {}
    for i, prob in enumerate(probs):
        structure = structure_of(prob.spec)
        mcmc = _sampler(
            structure, int(num_warmup), int(num_samples), int(num_chains), chain_method,
            float(target_accept), int(max_tree_depth), bool(dense_mass), interactive(progress),
        )
        k_init, k_run = jax.random.split(jax.random.fold_in(key, i))
        if init == "svi":
            svi_fit, _ = _fit_one(
                prob, k_init, guide="normal", optimizer=default_optimizer(0.02),
                max_steps=6000, chunk=250, tol=2e-4, num_draws=int(num_chains),
                progress=False,
            )
            start = jnp.asarray(pack(svi_fit.flat_draws(), prob.spec))
        else:
            m0 = jnp.asarray(prior(prob.spec)[0])
            start = m0 + init_jitter * jax.random.normal(k_init, (int(num_chains), m0.shape[0]))
        if int(num_chains) == 1:
            start = start[0]
        mcmc.run(k_run, prob.x, prob.f, init_params={"theta": start},
                 extra_fields=("diverging", "num_steps"))
        theta = np.asarray(mcmc.get_samples(group_by_chain=True)["theta"], np.float64)
        diverging = np.asarray(mcmc.get_extra_fields(group_by_chain=True)["diverging"])
        fits[prob.direction] = DirectionFit(prob.spec, unpack(theta, prob.spec), prob.n_obs)
        info[prob.direction] = {
            "num_warmup": int(num_warmup), "num_samples": int(num_samples),
            "num_chains": int(num_chains), "divergences": int(diverging.sum()),
            "mean_leapfrog_steps": float(
                np.mean(mcmc.get_extra_fields(group_by_chain=True)["num_steps"])
            ),
            "n_obs": int(prob.f.shape[0]),
        }
    meta = provenance(calibration, name=name, description=description, fit_info=info)
    return FittedModel(fits, "nuts", grid or Grid.paper(), meta)
