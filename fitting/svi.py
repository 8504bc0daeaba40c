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
import optax

from jaxpalp.grid import Grid
from models.calibration import Calibration
from models.fitted import DirectionFit, FittedModel
from models.mixture import DEFAULT_FAMILY, MixtureSpec, likelihood_model, prior, unpack

from ._prepare import Problem, interactive, problems, provenance, structure_of
from .inference import (
    GUIDES,
    LEARNING_RATE,
    SVIProgram,
    check_guide,
    default_optimizer,
    run_svi,
    svi_program,
)

__all__ = ["GUIDES", "default_optimizer", "fit_direction", "fit_svi"]

#: The SVI defaults of the mixture fits (``fit_svi``'s, and ``fit_nuts(init="svi")``'s):
#: step budget, chunk, tolerance (the learning rate is ``fitting.inference.LEARNING_RATE``).
MAX_STEPS = 6000
CHUNK = 250
TOL = 2e-4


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
    prob: Problem, key, *, guide: str, num_draws: int, progress: bool, optimizer=None,
    max_steps: int = MAX_STEPS, chunk: int = CHUNK, tol: float = TOL,
) -> tuple[DirectionFit, dict]:
    """SVI of one direction's problem: its :class:`models.DirectionFit` and fit info
    (``optimizer`` default: :func:`default_optimizer` at :data:`LEARNING_RATE`)."""
    optimizer = default_optimizer(LEARNING_RATE) if optimizer is None else optimizer
    program = _program(structure_of(prob.spec), guide, optimizer, chunk)
    draws, info = run_svi(
        program, (prob.x, prob.f), key, n_obs=int(prob.f.shape[0]), max_steps=max_steps,
        tol=tol, num_draws=num_draws, progress=progress, label=f"SVI {prob.direction}",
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
    guide: str = "normal",
    optimizer: optax.GradientTransformation | None = None,
    learning_rate: float = LEARNING_RATE,
    max_steps: int = MAX_STEPS,
    chunk: int = CHUNK,
    tol: float = TOL,
    num_draws: int = 400,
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
        guide: autoguide: "normal" (mean-field ``AutoNormal``), "mvn"
            (``AutoMultivariateNormal``) or "delta" (MAP, one draw).
        optimizer: an optax ``GradientTransformation``; default
            :func:`default_optimizer` (``learning_rate``).
        max_steps: step budget per direction.
        chunk: steps per jitted chunk (the convergence check's window).
        tol: convergence: decrease of the chunk-mean loss below ``tol`` nats / observation
            or below twice its standard error (:func:`fitting.inference.chunk_converged`).
        num_draws: guide draws kept as the posterior sample.
        seed: PRNG seed.
        progress: tqdm bars (default: when stderr is a terminal).
        directions: which directions to fit (default: all present).
        grid: the controller grid recorded in the model (default ``Grid.paper()``).
        name, description: provenance recorded in the model file.

    Returns:
        A :class:`models.FittedModel` (method "svi"); ``meta["fit_info"]`` has the steps,
        convergence flag and chunk losses per direction.
    """
    check_guide(guide)
    for name_, v, lo in (("max_steps", max_steps, 1), ("chunk", chunk, 1), ("num_draws",
                                                                             num_draws, 1)):
        if int(v) < lo:
            raise ValueError(f"{name_}: expected an integer >= {lo}, got {v!r}")
    opt = optimizer if optimizer is not None else default_optimizer(learning_rate)
    probs = problems(
        calibration, family=family, n_components=n_components, depth_degree=depth_degree,
        stiffness_degree=stiffness_degree, directions=directions,
    )
    key = jax.random.PRNGKey(seed)
    fits, info = {}, {}
    for i, prob in enumerate(probs):
        fits[prob.direction], info[prob.direction] = fit_direction(
            prob, jax.random.fold_in(key, i), guide=guide, optimizer=opt,
            max_steps=int(max_steps), chunk=int(chunk), tol=float(tol),
            num_draws=int(num_draws), progress=interactive(progress),
        )
    meta = provenance(calibration, name=name, description=description, fit_info=info)
    return FittedModel(fits, "svi", grid or Grid.paper(), meta)
