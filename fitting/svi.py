"""Stochastic variational inference of the likelihood mixtures (NumPyro SVI with optax).

One fit per direction (the two directions share no parameter), each a run of the one
inference runner (:mod:`fitting.inference`: jitted ``lax.scan`` chunks of ``chunk`` steps,
stopped when a chunk's decrease of the loss is below ``tol`` nats per observation or
below the Monte Carlo noise of the ELBO estimate). A tqdm bar shows progress when
interactive.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from jaxpalp.grid import Grid
from models.calibration import Calibration
from models.fitted import DirectionFit, FittedModel
from models.mixture import DEFAULT_FAMILY, MixtureSpec, likelihood_model, prior, unpack

from ._prepare import Problem, interactive, problems, provenance, structure_of
from .config import FIT_SVI, SVIConfig
from .inference import GUIDES, SVIProgram, default_optimizer, run_svi, svi_program

__all__ = ["GUIDES", "default_optimizer", "fit_direction", "fit_svi"]


@functools.lru_cache(maxsize=16)
def _program(structure: MixtureSpec, guide: str, optimizer, chunk: int) -> SVIProgram:
    """The SVI program of one model structure (:func:`fitting.inference.svi_program`).

    Keyed on the spec's *structure* (family, components, degrees; the data scaling is in
    the design), so both directions and repeated fits reuse one compiled program.
    """

    def model(x, f=None):
        likelihood_model(x, f, spec=structure)

    # start at the prior mean (deterministic; sampling a median costs a compile)
    start = {"theta": jnp.asarray(prior(structure)[0])}
    return svi_program(model, guide=guide, init_values=start, optimizer=optimizer,
                       chunk=chunk, sites=("theta",))


def fit_direction(
    prob: Problem, key, svi: SVIConfig = FIT_SVI, *, progress: bool = False,
) -> tuple[DirectionFit, dict]:
    """SVI of one direction's problem: its :class:`models.DirectionFit` and fit info."""
    program = _program(structure_of(prob.spec), svi.guide, svi.opt(), svi.chunk)
    draws, info = run_svi(
        program, (prob.x, prob.f), key, svi, n_obs=int(prob.f.shape[0]), progress=progress,
        label=f"SVI {prob.direction}",
    )
    theta = draws["theta"][None]  # (chain 1, draw, p)
    return DirectionFit(prob.spec, unpack(theta, prob.spec), prob.n_obs), info


def fit_svi(
    calibration: Calibration,
    *,
    family: str | dict[str, str] = DEFAULT_FAMILY,
    n_components: int = 3,
    depth_degree: int = 3,
    stiffness_degree: int = 3,
    svi: SVIConfig = FIT_SVI,
    seed: int = 0,
    progress: bool | None = None,
    directions: tuple[str, ...] | None = None,
    grid: Grid | None = None,
    name: str = "",
    description: str = "",
) -> FittedModel:
    """Fit the mixture of :mod:`models.mixture` to each direction by SVI.

    Args:
        calibration: validated calibration rows (``fitting.data``).
        family: component family, or a dict by direction.
        n_components: mixture components C.
        depth_degree, stiffness_degree: Legendre degrees of the smooth parametrisation.
        svi: the SVI settings (:class:`fitting.config.SVIConfig`: guide, step budget per
            direction, chunk, tolerance, optimiser, draws kept); default
            :data:`fitting.config.FIT_SVI` (mean-field guide, 6000 steps, tol 2e-4).
        seed: PRNG seed.
        progress: tqdm bars (default: when stderr is a terminal).
        directions: which directions to fit (default: all present).
        grid: the controller grid recorded in the model (default ``Grid.paper()``).
        name, description: provenance recorded in the model file.

    Returns:
        A :class:`models.FittedModel` (method "svi"); ``meta["fit_info"]`` has the steps,
        convergence flag and chunk losses per direction.
    """
    if not isinstance(svi, SVIConfig):
        raise TypeError(f"svi: expected a fitting.config.SVIConfig, got {type(svi).__name__}")
    probs = problems(
        calibration, family=family, n_components=n_components, depth_degree=depth_degree,
        stiffness_degree=stiffness_degree, directions=directions,
    )
    key = jax.random.PRNGKey(seed)
    fits, info = {}, {}
    for i, prob in enumerate(probs):
        fits[prob.direction], info[prob.direction] = fit_direction(
            prob, jax.random.fold_in(key, i), svi, progress=interactive(progress))
    meta = provenance(calibration, name=name, description=description, fit_info=info)
    return FittedModel(fits, "svi", grid or Grid.paper(), meta)
