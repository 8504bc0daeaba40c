"""The paper's evaluation, reproduced in simulation: policies x likelihoods (the study).

Protocol (after the paper's "Evaluation of the algorithm"): nodules at 2, 4, 6 and 8 mm
and no nodule. The likelihoods are fitted on a *training* campaign; the episodes sense a
*held-out* campaign simulated with another key (another uneven surface, other sweep
noise: "nodules not used for fitting"). Two fidelities:

- **prominence level**: every sweep resamples a trial of the held-out campaign at the
  action's (direction, stiffness, condition) (:func:`jaxpalp.studies.episodes.campaign_sense`):
  the empirical distribution of simulated sweeps, no model in between; thousands of
  episodes per configuration, batched and sharded.
- **trace level** (:func:`trace_evaluation`): raw simulated sweeps through the signal
  pipeline inside the episode loop (:func:`jaxpalp.studies.episodes.trace_level`), each
  episode on a fresh uneven surface, in two designs: the nodule at the calibrated depths,
  and at depths drawn uniformly in [2, 8] mm (between the calibrated ones). The prominence
  level stays at the calibrated depths: a campaign exists only there.

Policies: min-variance (the paper's), expected information gain, fixed 0.68, random.
Likelihoods: the fitted mixtures (``models.to_table`` of a fitted model, or its
posterior-predictive table) and the paper's KDE route (``models.fit_kde`` on the
training campaign).

:func:`run_study` runs it all and returns plain results; the report (markdown, figures,
files) is the command line's: ``jaxpalp evaluate`` (:mod:`jaxpalp.cli.evaluate`).
"""

from __future__ import annotations

import datetime
import functools
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxpalp import Controller, Grid, Thresholds
from jaxpalp.batch import DEFAULT_LANES, run_episodes
from jaxpalp.controller import RULES
from jaxpalp.grid import ZERO_POINTS
from jaxpalp.studies.episodes import (
    campaign_episode,
    campaign_sense,
    chunk_size,
    protocol_cells,
    run_batched,
    run_chunks,
)
from jaxpalp.studies.metrics import summarise
from jaxpalp.summary import result_dict, sweep_rows

from . import distributed

CASE_DEPTHS_MM = (2.0, 4.0, 6.0, 8.0)


@dataclass
class EvalConfig:
    """What ``evaluate`` runs (defaults: the full protocol)."""

    episodes_per_case: int = 2000
    rules: tuple[str, ...] = RULES
    likelihoods: tuple[str, ...] = ("mixture", "kde")
    thresholds: Thresholds = Thresholds()
    seed: int = 0
    threshold_sweep: bool = True
    trace_episodes_per_case: int = 20
    trace_rules: tuple[str, ...] = ("min_variance", "eig")
    progress: bool = False
    prominence: bool = True  # False: the trace level only (no campaign needed)
    #: the site effect of the longitudinal sweeps (``models.SiteFit``): the trace level
    #: runs every rule with it too ("rule+site"); None: the independent likelihoods only
    site_fit: object = None
    #: the peak-width term (``models.width.WidthFit``) that goes with ``site_fit``: the trace
    #: level runs every rule with both too ("rule+site+width"); None: not run
    width_fit: object = None
    #: the longitudinal peak's x offset (``models.position.PositionFit``): with
    #: ``width_fit``, the trace level runs every rule with all three ("rule+site+width+x")
    position_fit: object = None
    #: where the trace level's longitudinal sweeps find their zero indentation
    #: (``jaxpalp.grid.ZERO_POINTS``: "start", the paper's, or "nodule", the line's middle
    #: over the estimate); the model must be calibrated so
    longitudinal_zero: str = "start"
    #: the lateral sweeps' stiffness rule (``jaxpalp.controller.LATERAL_RULES``: "fixed",
    #: K_detect, the paper's; "info", argmax I(F_K; N)) and the sweeps allowed past the IG
    #: stop while P(N) is ambiguous (0: the paper's stopping rule), for every controller
    lateral_rule: str = "fixed"
    ambiguous_sweeps: int = 0


def condition_lookup(grid: Grid, depths_mm) -> np.ndarray:
    """cell -> campaign condition index (depth cells of the cases, then no nodule)."""
    look = np.full(grid.n_depth + 1, -1, np.int32)
    for c, d in enumerate(depths_mm):
        look[grid.depth_index(d)] = c
    look[grid.n_depth] = len(depths_mm)
    return look


def held_out_prominences(test_ds, grid: Grid) -> np.ndarray:
    """(direction, stiffness, condition, trial) prominences of the held-out campaign,
    invalid trials as NaN, on the grid's stiffness levels and the cases' conditions."""
    p = test_ds["prominence"].transpose("direction", "stiffness", "condition", "trial")
    if "valid" in test_ds:
        p = p.where(test_ds["valid"].transpose(*p.dims))
    p = p.sel(direction=["lateral", "longitudinal"])
    k = test_ds["stiffness"].values
    if len(k) != grid.n_stiffness or not np.allclose(k, grid.stiffnesses, atol=1e-6):
        raise ValueError(
            f"test campaign: stiffness: expected the grid's levels {grid.stiffnesses.tolist()}, "
            f"got {k.tolist()}"
        )
    want = [f"d{int(d)}" for d in CASE_DEPTHS_MM] + ["none"]
    return np.asarray(p.sel(condition=want).values, np.float32)


def _chunk(ctrl: Controller) -> int:
    """Episodes per compiled call for this controller: the information-gain rule's
    quadrature (``jaxpalp.policy.EIGQuadrature``) is shared by the batch and holds only
    (S, n) floats per episode, so both rules take the same chunk."""
    return 4096


@functools.partial(jax.jit, static_argnames=("lanes",))
def _campaign_lanes(ctrl: Controller, prominence, look, keys, cells, lanes: int):
    """:func:`jaxpalp.studies.episodes.campaign_episode` of every (key, cell), on refilled lanes
    (:func:`jaxpalp.batch.run_episodes`); one program per (controller configuration,
    shapes, lanes)."""

    def sense(key, action, cell):
        return campaign_sense(prominence, look[cell])(key, action)

    return run_episodes(ctrl, sense, keys, cells, lanes=lanes)


def campaign_lanes(ctrl: Controller, cells, key, prominence, look, *, chunk: int,
                   progress: bool = False, desc: str = "episodes"):
    """``run_batched(ctrl, cells, key, chunk=chunk, episode=(campaign_episode,
    (prominence, look)))`` on one device, the episodes of each chunk on refilled lanes
    (:func:`jaxpalp.batch.run_episodes`, ``min(chunk, DEFAULT_LANES)`` lanes) instead of
    one vmapped loop that runs every episode as long as the chunk's longest: the same keys
    (episode i: ``fold_in(key, i)``) and chunks, the same episodes.

    Returns:
        (outcome of every episode, the final states of the last chunk), as ``run_batched``.
    """
    cells = np.asarray(cells, np.int32)
    chunk = chunk_size(cells.shape[0], chunk, 1)
    lanes = min(chunk, DEFAULT_LANES)

    def run(keys, c):
        return _campaign_lanes(ctrl, prominence, look, keys, c, lanes=lanes)

    return run_chunks(ctrl, cells, key, run, chunk=chunk, progress=progress, desc=desc)


def _run_campaign(ctrl: Controller, cells, key, prominence, look, *, chunk: int,
                  progress: bool = False, desc: str = "episodes"):
    """The campaign episodes of ``cells``: on refilled lanes (:func:`campaign_lanes`) in a
    one-device process; sharded over the devices (``jaxpalp.studies.episodes.run_batched``) or
    split over the processes of a jax.distributed job (``distributed.run_batched``)
    otherwise, vmapped. The same episodes either way."""
    episode = (campaign_episode, (prominence, look))
    if jax.process_count() > 1:  # each process runs its share of the episodes (gathered)
        return distributed.run_batched(ctrl, cells, key, progress=progress, desc=desc,
                                       chunk=chunk, episode=episode)
    if len(jax.local_devices()) > 1:
        return run_batched(ctrl, cells, key, progress=progress, desc=desc, chunk=chunk,
                           episode=episode)
    return campaign_lanes(ctrl, cells, key, prominence, look, chunk=chunk, progress=progress,
                          desc=desc)


def run_configuration(
    grid: Grid, tables: dict, rule: str, prominence: np.ndarray, cfg: EvalConfig, key
):
    """Episodes of one (likelihood tables, rule) configuration against the held-out data."""
    ctrl = Controller(grid, tables["lateral"], tables["longitudinal"],
                      thresholds=cfg.thresholds, rule=rule, lateral_rule=cfg.lateral_rule,
                      ambiguous_sweeps=cfg.ambiguous_sweeps)
    look = jnp.asarray(condition_lookup(grid, CASE_DEPTHS_MM))
    cells = protocol_cells(grid, CASE_DEPTHS_MM, cfg.episodes_per_case)
    out, _ = _run_campaign(ctrl, cells, key, jnp.asarray(prominence), look,
                           chunk=_chunk(ctrl), progress=cfg.progress, desc=f"{rule}")
    return ctrl, out


def representative_palpations(ctrl: Controller, prominence, key,
                              like_n_episodes: int | None = None) -> list:
    """One palpation per nodule depth, as (depth, rows, result) for the Fig. 14 plot.

    Args:
        ctrl, prominence, key: as for :func:`run_configuration`.
        like_n_episodes: the episode count of a :func:`run_configuration` run with this
            controller: the palpations then run in a batch of its chunk size, reusing its
            compiled program (the four palpations are the batch's first episodes).
    """
    grid = ctrl.grid
    look = jnp.asarray(condition_lookup(grid, CASE_DEPTHS_MM))
    cases = protocol_cells(grid, CASE_DEPTHS_MM, 1)[:-1]
    n = len(cases) if like_n_episodes is None else int(like_n_episodes)
    devices = len(jax.local_devices())
    chunk = chunk_size(n, _chunk(ctrl), devices)
    batch = np.resize(cases, max(chunk, len(cases)))
    if devices > 1 or jax.process_count() > 1:
        _, states = run_batched(ctrl, batch, key, chunk=chunk,
                                episode=(campaign_episode, (jnp.asarray(prominence), look)))
    else:
        _, states = campaign_lanes(ctrl, batch, key, jnp.asarray(prominence), look,
                                   chunk=chunk)
    out = []
    for i, d in enumerate(CASE_DEPTHS_MM):
        st = jax.tree.map(lambda a, i=i: a[i], states)
        out.append((d, sweep_rows(ctrl, st), result_dict(ctrl, st)))
    return out


def tradeoff(grid, tables, prominence, cfg: EvalConfig, key, rule="eig") -> list[dict]:
    """Depth RMSE and sweeps over a grid of (P_d^th, IG^th) (P_N^th fixed)."""
    rows = []
    small = EvalConfig(**{**cfg.__dict__, "episodes_per_case": max(cfg.episodes_per_case // 4,
                                                                   50), "progress": False})
    for p_d in (0.5, 0.6, 0.7, 0.8, 0.9):
        for ig in (0.005, 0.02, 0.05):
            small.thresholds = Thresholds(cfg.thresholds.p_nodule, p_d, ig)
            ctrl, out = run_configuration(grid, tables, rule, prominence, small, key)
            s = summarise(out, grid.depths, ctrl.thresholds.p_nodule)["overall"]
            rows.append({"p_depth": p_d, "info_gain": ig, **s})
    return rows


TRACE_DESIGNS = {"calibrated": None, "uniform": (2.0, 8.0)}
"""Trace-level designs: the nodule at the calibrated depths (the paper's cases), or at a
depth drawn uniformly in [2, 8] mm (between the calibrated ones, as in a patient)."""


def trace_evaluation(grid, tables, test_seed: int, cfg: EvalConfig, key) -> dict:
    """Trace-level episodes (raw simulated sweeps through the signal pipeline).

    Every episode has an uneven surface of its own, drawn from its key
    (``jaxpalp.studies.episodes.trace_level``'s ``fresh_surfaces``: the phantom's, the test
    seed's ``random_surface``, only fixes the shapes) and places its nodule and lateral line
    at random (``jaxpalp.studies.episodes.trace_geometry``). Each rule runs both
    :data:`TRACE_DESIGNS` on the same episode keys (one compiled program per rule): the
    calibrated depths, and uniform depths in [2, 8] mm (as many nodule episodes, each case's
    count times four); with ``cfg.site_fit``, each rule again with the site effect of the
    longitudinal sweeps (``"<rule>+site"``, :mod:`jaxpalp.site`), and with ``cfg.width_fit``
    with the peak width too (``"<rule>+site+width"``, :mod:`jaxpalp.width`), and with
    ``cfg.position_fit`` the longitudinal x offset and the lateral tactile bias curve as
    well (``"+site+width+x"``, :mod:`models.position`), on the same keys.

    Returns:
        {"episodes_per_case", "designs": {design: {rule: summarise dict}}, "summaries":
        the calibrated design's (as before)}.
    """
    from jaxpalp import sim
    from jaxpalp.signal import SignalParams
    from jaxpalp.studies.episodes import trace_level

    surface = sim.random_surface(jax.random.key(test_seed))
    phantom = sim.ecoflex_phantom(surface=surface, nodule_depth_mm=[5.0], nodule_x_mm=[0.0],
                                  nodule_y_mm=[0.0])
    probe = sim.vlm_probe(grid.k_detect)
    lon_p, zero_mm = None, 0.0
    if cfg.longitudinal_zero != "start":
        lon_p = sim.longitudinal_protocol()
        zero_mm = ZERO_POINTS[cfg.longitudinal_zero] * lon_p.length_mm
        lon_p = lon_p.replace(zero_along_mm=zero_mm)
    cells = protocol_cells(grid, CASE_DEPTHS_MM, cfg.trace_episodes_per_case)
    designs = {name: {} for name in TRACE_DESIGNS}
    sites = {"": (None, None)}
    if cfg.site_fit is not None:
        site = cfg.site_fit.site_effect(tables["longitudinal"], grid.depths, grid.stiffnesses)
        sites["+site"] = (site, None)
        if cfg.width_fit is not None:
            width = cfg.width_fit.width_effect(cfg.site_fit, grid.depths, grid.stiffnesses)
            sites["+site+width"] = (site, width)
            if cfg.position_fit is not None:  # and the lateral tactile bias curve
                c = cfg.position_fit.tactile_correction()
                sites["+site+width+x"] = (site, width, cfg.position_fit.offset_on(
                    grid.depths, grid.stiffnesses), SignalParams(tactile_x_correction=c))
    for rule in cfg.trace_rules:
        for suffix, (site, width, *position) in sites.items():
            ctrl = Controller(grid, tables["lateral"], tables["longitudinal"],
                              thresholds=cfg.thresholds, rule=rule, max_sweeps=15, site=site,
                              width=width, x_offset=position[0] if position else None,
                              lateral_rule=cfg.lateral_rule,
                              ambiguous_sweeps=cfg.ambiguous_sweeps)
            for name, depth_range in TRACE_DESIGNS.items():
                o, xy, _ = trace_level(ctrl, phantom, probe, cells, key, chunk=len(cells),
                                       longitudinal_protocol=lon_p,
                                       signal_params=position[1] if position else None,
                                       depth_range_mm=depth_range, progress=cfg.progress,
                                       fresh_surfaces=True,
                                       desc=f"trace {rule}{suffix} {name}")
                designs[name][rule + suffix] = summarise(
                    o, grid.depths, ctrl.thresholds.p_nodule, true_xy_mm=(xy[:, 0], xy[:, 1]))
    return {"episodes_per_case": cfg.trace_episodes_per_case, "designs": designs,
            "summaries": designs["calibrated"],
            "longitudinal_zero_along_mm": float(zero_mm)}


class Study(NamedTuple):
    """What :func:`run_study` found.

    Attributes:
        results: plain (JSON-able) results: "meta" (date, machine, seeds, thresholds,
            model, devices), "prominence" ({"likelihood/rule": :func:`summarise` dict}),
            optionally "skipped" (configurations not run), "trace" (episodes_per_case,
            summaries by rule) and "tradeoff" (rows of :func:`tradeoff`).
        palpations: {rule: [(depth mm, sweep rows, result) per nodule depth]}: one
            representative palpation per case of the mixture likelihoods (Fig. 14).
        depths_mm: the controller grid's depths (mm), the x axis of P(d).
    """

    results: dict
    palpations: dict
    depths_mm: np.ndarray


def likelihood_tables(model, kde, grid: Grid, likelihoods) -> dict:
    """{"mixture" / "kde": {direction: MixtureTable}} of the likelihoods asked for."""
    import models

    likes = {}
    if "mixture" in likelihoods:
        likes["mixture"] = {d: models.to_table(model, grid, d) for d in models.DIRECTIONS}
    if "kde" in likelihoods and kde is not None:
        likes["kde"] = {d: models.to_table(kde, grid, d) for d in models.DIRECTIONS}
    return likes


def run_study(model, kde, train_seed: int, test_ds, test_seed: int, cfg: EvalConfig,
              machine: str = "", model_name: str = "") -> Study:
    """Run every configuration of ``cfg`` against the held-out campaign.

    Args:
        model: a fitted mixture model (``fitting.load`` / ``models.load_default``).
        kde: the KDE route fitted on the same training campaign (or None to skip it).
        train_seed: the training campaign's seed (reported).
        test_ds: the held-out campaign Dataset (None with ``cfg.prominence`` False).
        test_seed: its seed (reported).
        cfg: what to run.
        machine, model_name: reported in the results' meta.
    """
    grid = Grid.paper()
    likes = likelihood_tables(model, kde, grid, cfg.likelihoods)
    key = jax.random.key(cfg.seed)
    results = {"meta": {
        "date": datetime.date.today().isoformat(), "machine": machine,
        "episodes_per_case": cfg.episodes_per_case if cfg.prominence else 0,
        "train_seed": train_seed,
        "test_seed": test_seed, "thresholds": list(cfg.thresholds), "model": model_name,
        "devices": [str(d) for d in jax.local_devices()],
        "trace_only": not cfg.prominence,
        "lateral_rule": cfg.lateral_rule, "ambiguous_sweeps": int(cfg.ambiguous_sweeps),
    }, "prominence": {}}
    palpations = {}
    if cfg.prominence:
        prominence = held_out_prominences(test_ds, grid)
        _prominence_level(grid, likes, prominence, cfg, key, results, palpations)
    if cfg.trace_episodes_per_case > 0 and "mixture" in likes:
        results["trace"] = trace_evaluation(grid, likes["mixture"], test_seed, cfg,
                                            jax.random.fold_in(key, 2))
    if cfg.prominence and cfg.threshold_sweep and "mixture" in likes:
        results["tradeoff"] = tradeoff(grid, likes["mixture"], prominence, cfg, key)
    return Study(results, palpations, np.asarray(grid.depths))


def _prominence_level(grid, likes, prominence, cfg, key, results, palpations) -> None:
    """The prominence-level configurations (likelihood x rule), into ``results``."""
    for like, tables in likes.items():
        for rule in cfg.rules:
            ctrl, out = run_configuration(grid, tables, rule, prominence, cfg, key)
            results["prominence"][f"{like}/{rule}"] = summarise(out, grid.depths,
                                                                ctrl.thresholds.p_nodule)
            if like == "mixture" and rule in ("min_variance", "eig"):
                palpations[rule] = representative_palpations(
                    ctrl, prominence, jax.random.fold_in(key, 1), len(out.cell))
