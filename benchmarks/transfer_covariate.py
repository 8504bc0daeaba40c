"""The covariate-conditioned likelihood experiments: zero-shot and few-shot transfer with
the covariate model fitted on a simulated library (:func:`run_covariate`), and the active
few-shot plan against stratified draws (:func:`run_active`)."""

from __future__ import annotations

import os
import sys
import tempfile
import time
from pathlib import Path
from typing import NamedTuple

import numpy as np
from transfer_cache import features_fn, simulate, simulator_fingerprint, target_covariates
from transfer_config import COV_SIZES, OUTSIDE, TARGETS, WEAK
from transfer_runs import Timer, fold_setup, summarise_runs
from transfer_tables import (
    active_markdown,
    covariate_markdown,
    format_active_row,
    format_covariate_row,
    write_results,
)

from fitting.bootstrap import ratio_interval


def _phi_shift(model, zs_prior) -> dict:
    """How far a few-shot posterior moved each tissue parameter from the covariate
    prediction, in prior sds (per direction, mean over the draws' posterior means)."""
    out = {}
    for d, info in model.meta["fit_info"]["transfer"].items():
        p = zs_prior[d]
        out[d] = ((np.asarray(info["phi_mean"]) - np.asarray(p.loc))
                  / np.asarray(p.scale)).tolist()
    return out


class CovariateSetup(NamedTuple):
    """What every covariate evaluation starts from (:func:`covariate_setup`)."""

    size: dict
    cache: Path
    feature_impl: str
    t_start: float
    timed: Timer
    design: list
    shape: object
    cm: object
    fit_info: dict


def covariate_setup(reduced: bool, *, cache, seed: int, log, repeats: int | None,
                     targets: tuple[str, ...] | None, method: str,
                     library: int | None, model_path=None) -> CovariateSetup:
    """The sizes, the simulated library and the covariate model fitted on it (or loaded
    from the cache, keyed by everything it depends on) of :func:`run_covariate`;
    ``model_path``: a covariate model file to use instead (no library is simulated)."""
    from fitting.data import from_campaign
    from fitting.svi import fit_svi
    from fitting.transfer import (
        fit_covariate_model,
        library_covariates,
        library_design,
        save_covariate_model,
        simulate_library,
    )
    from models.calibration import concat

    size = dict(COV_SIZES[bool(reduced)])
    if repeats is not None:
        size["n_repeats"] = int(repeats)
    if library is not None:
        size["library"] = int(library)
    if targets:
        bad = [t for t in targets if t not in (TARGETS | OUTSIDE | WEAK)]
        if bad:
            raise ValueError(f"targets: expected names in {(*TARGETS, *OUTSIDE, *WEAK)}, got {bad}")
        size["targets"] = tuple(targets)
    cache = Path(cache) if cache else Path(tempfile.gettempdir()) / "jaxpalp_transfer_cache"
    feats, feature_impl = features_fn()
    tag = f"_{simulator_fingerprint()}{'' if feats is None else '_ref'}"
    t_start = time.perf_counter()
    timed = Timer()

    if model_path is not None:
        from fitting.transfer import load_covariate_model

        cm = timed("library fit", lambda: load_covariate_model(model_path))
        log(f"covariate model loaded from {model_path}")
        return CovariateSetup(size, cache, feature_impl, t_start, timed, [], cm.shape, cm,
                               cm.shape.meta["fit_info"]["covariate_fit"])

    from jaxpalp.grid import PAPER_STIFFNESSES

    # the first n points of one 16-point hypercube (a smaller library keeps its phantoms)
    design = library_design(max(16, size["library"]), seed)[: size["library"]]
    lib = timed("simulate", lambda: simulate_library(
        design, cache, n_trials=size["library_trials"],
        stiffnesses=PAPER_STIFFNESSES[:: size["library_stride"]], features_fn=feats,
        tag=tag, log=log))
    # the lab's reference phantom (the paper's: 25 mm, 16 mm nodules, 30 mm/s) is in the
    # library too: its calibration is the one a lab has in any case
    src = timed("simulate", lambda: simulate(
        "source", 1000, {"stiffness_stride": size["source_stride"]}, cache,
        size["source_trials"]))
    cals = [from_campaign(src, min_trials=1)] + [from_campaign(ds, min_trials=1) for ds in lib]
    covs = [library_covariates({})] + [library_covariates(o) for o in design]
    # the pooled shape and the covariate model are cached with everything they depend on
    # in the name, so that one call per target (in parallel processes) fits them once
    fit_key = (f"{size['library']}_{size['library_trials']}_{size['library_stride']}_"
               f"{size['source_trials']}_{size['source_stride']}_d{size['degree']}_"
               f"{method}_s{seed}{tag}")
    shape_path = cache / f"covariate_shape_{fit_key}.nc"
    cm_path = cache / f"covariate_model_{fit_key}.nc"
    if shape_path.exists() and cm_path.exists():
        from fitting.persist import load as load_model
        from fitting.transfer import load_covariate_model

        shape = timed("library fit", lambda: load_model(shape_path))
        cm = timed("library fit", lambda: load_covariate_model(cm_path))
        log(f"pooled shape and covariate model loaded from the cache ({cm_path.name})")
    else:
        from fitting.persist import save as save_model

        shape = timed("library fit", lambda: fit_svi(concat(cals), seed=seed,
                                                     name="sim-covariate-library"))
        cm = timed("library fit", lambda: fit_covariate_model(
            shape, cals, covs, seed=seed, method=method, degree=size["degree"],
            name="sim-covariate-library"))
        cache.mkdir(parents=True, exist_ok=True)
        save_model(shape, shape_path)
        save_covariate_model(cm, cm_path)
    fit_info = cm.shape.meta["fit_info"]["covariate_fit"]
    log(f"covariate model fitted on {len(cals)} library phantoms "
        f"({sum(map(len, cals))} rows); tau " + "; ".join(
            f"{d} {np.round(v['tau_mean'], 3).tolist()}" for d, v in fit_info.items()))
    return CovariateSetup(size, cache, feature_impl, t_start, timed, design, shape, cm,
                           fit_info)


def run_covariate(reduced: bool = False, *, cache: str | os.PathLike | None = None,
                  seed: int = 0, log=print, repeats: int | None = None,
                  targets: tuple[str, ...] | None = None, method: str = "svi",
                  library: int | None = None) -> dict:
    """Zero-shot and few-shot (n = 25) with the covariate model against a full
    refit, on the five targets and the two :data:`OUTSIDE` the library's span.

    The covariate model (``fitting.transfer.fit_covariate_model``) is fitted once on a
    simulated library (``library_design`` / ``simulate_library``; none of it a target
    campaign), on the shape of a model fitted on the library's pooled rows. Per target and
    fold (the two-campaign design of :func:`run`): the full refit, the pooled library as
    it is (no covariates), the zero-shot model from the target's covariates alone, the
    few-shot transfer with covariates (n sweeps) and the few-shot transfer of the same
    shape without them (the hand-set population prior), all in closed loop on the other
    campaign with the same episode key.
    """
    import warnings

    import jax

    from fitting.data import from_campaign
    from fitting.svi import fit_svi
    from fitting.transfer import (
        few_shot,
        few_shot_transfer,
        population_for,
        transfer,
        zero_shot,
    )
    from models.covariate import CovariateSpanWarning

    setup = covariate_setup(reduced, cache=cache, seed=seed, log=log, repeats=repeats,
                             targets=targets, method=method, library=library)
    size, cache, timed, design = setup.size, setup.cache, setup.timed, setup.design
    shape, cm, fit_info, t_start = setup.shape, setup.cm, setup.fit_info, setup.t_start
    feature_impl, timings = setup.feature_impl, timed.timings
    rows = []
    names = (*TARGETS, *OUTSIDE, *WEAK)
    for name in size["targets"]:
        idx = names.index(name)
        camps = [timed("simulate", lambda f=f, idx=idx, name=name: simulate(
            name, 2000 + idx + 100 * f, size, cache)) for f in range(2)]
        c = target_covariates(name)
        far = name in OUTSIDE  # asked for: show what extrapolation costs
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", CovariateSpanWarning)
            zs = zero_shot(cm, c, n_nodes=size["nodes"], seed=seed, extrapolate=far)
            prior = population_for(cm, c, seed=seed, extrapolate=far)
        span_notes = sorted({str(w.message).split(": outside")[0].split(".")[-1]
                             for w in caught if issubclass(w.category, CovariateSpanWarning)})
        runs = {k: [] for k in ("refit", "library", "zero_shot")}
        draws = {f"{kind}{n}": [] for n in size["shots"] for kind in ("cov_n", "plain_n")}
        shifts = []
        for f in range(2):
            train, test, key, evaluate = fold_setup(camps, f, seed + 17 * idx, size, timed)

            refit = timed("full fit", lambda train=train: fit_svi(from_campaign(train),
                                                                  seed=seed))
            runs["refit"].append(evaluate(refit))
            runs["library"].append(evaluate(shape))
            runs["zero_shot"].append(evaluate(zs))
            for n in size["shots"]:
                fold_c, fold_p = [], []
                for r in range(size["n_repeats"]):
                    kk = jax.random.fold_in(jax.random.PRNGKey(seed + 1000 * f + 17 * idx),
                                            1000 * n + r)
                    cal = few_shot(train, n, kk, lateral_share=size["lateral_share"])
                    with warnings.catch_warnings():
                        warnings.simplefilter("ignore", CovariateSpanWarning)
                        m = timed("transfer", lambda cal=cal, r=r, c=c, far=far:
                                  few_shot_transfer(cm, c, cal, seed=seed + r,
                                                    extrapolate=far))
                    shifts.append(_phi_shift(m, prior))
                    fold_c.append(evaluate(m))
                    mp = timed("transfer", lambda cal=cal, r=r: transfer(shape, cal,
                                                                         seed=seed + r))
                    fold_p.append(evaluate(mp))
                runs.setdefault(f"cov_n{n}", []).extend(fold_c)
                runs.setdefault(f"plain_n{n}", []).extend(fold_p)
                draws[f"cov_n{n}"].append([x["rmse_mm"] for x in fold_c])
                draws[f"plain_n{n}"].append([x["rmse_mm"] for x in fold_p])
        ev = {k: summarise_runs(v) | {"rmse_folds_mm": [x["rmse_mm"] for x in v]}
              for k, v in runs.items()}
        den = ev["refit"]["rmse_folds_mm"]
        ev["zero_shot"]["ratio_to_refit"] = ev["zero_shot"]["rmse_mm"] / float(np.mean(den))
        ev["library"]["ratio_to_refit"] = ev["library"]["rmse_mm"] / float(np.mean(den))
        for k, d in draws.items():
            ratio, lo, hi = ratio_interval(d, den, seed=seed)
            ev[k] |= {"rmse_draws_mm": d, "ratio_to_refit": ratio,
                      "ratio_interval_90": [lo, hi]}
        shift = {d: np.mean([s[d] for s in shifts], axis=0).round(3).tolist()
                 for d in shifts[0]} if shifts else {}
        rows.append({"target": name, "description": (TARGETS | OUTSIDE | WEAK)[name][2],
                     "outside_span": span_notes, "covariates": c, "results": ev,
                     "phi_shift_in_prior_sd": shift,
                     "zero_shot_phi": zs.meta["fit_info"]["zero_shot"]["by_direction"]})
        log(format_covariate_row(rows[-1], size["shots"]))
    out = {"reduced": bool(reduced), "sizes": {k: list(v) if isinstance(v, tuple) else v
                                               for k, v in size.items()},
           "features": feature_impl, "simulator": simulator_fingerprint(), "method": method,
           "library": {"design": design, "tau_mean": {d: v["tau_mean"] for d, v in
                                                       fit_info.items()},
                       "covariates": {d: cf.covariates.to_dict() for d, cf in
                                      cm.fits.items()}},
           "rows": rows, "timings_s": timings, "total_s": time.perf_counter() - t_start}
    suffix = ("_reduced" if reduced else "") + (
        "_" + "_".join(size["targets"]) if targets else "")
    return write_results(f"transfer_covariate{suffix}", out, covariate_markdown(out), log)


def _cells_of(cal) -> list[tuple[str, str, float]]:
    """(direction, condition, stiffness) of each sweep of a few-shot calibration."""
    from jaxpalp.lab.calibration_design import condition_of_depth

    return [(str(d), "none" if not np.isfinite(dd) else condition_of_depth(float(dd)),
             float(k)) for d, k, dd in zip(cal.direction, cal.stiffness_nm_per_rad,
                                           cal.depth_mm, strict=True)]


def run_active(reduced: bool = False, *, cache: str | os.PathLike | None = None,
               seed: int = 0, log=print, repeats: int | None = None,
               targets: tuple[str, ...] | None = None, method: str = "svi",
               library: int | None = None, shots: tuple[int, ...] | None = None,
               episodes: int | None = None, model_path=None,
               tau_floor: float | None = None) -> dict:
    """The active few-shot plan (``fitting.transfer.active_plan``) against
    the stratified draws (``few_shot``), both with the covariate model's prior.

    The covariate model and the targets' campaigns are :func:`run_covariate`'s (the same
    sizes and cache keys). Per target the plan is chosen once, from the target's
    covariates alone, over the campaign's levels, every condition and both directions;
    per fold and repeat its rows are taken from the training campaign at the plan's cells
    (trial drawn at random; the plan repeats a cell at most as often as the campaign has
    trials), against the stratified draw of the same repeat (the keys of
    :func:`run_covariate`), and a full refit; every model palpates the other campaign with
    the same episode key. Reported: depth RMSE ratios to the refit and the expected
    information I(F_S; latent-effect node) of each design
    (``fitting.transfer.plan_information``, nats, under the model's own spread).
    ``tau_floor``: also the robust plan (``active_plan(..., tau_floor=)``: planned as if
    every tissue parameter's latent sd were at least that fraction of its unit).
    """
    import warnings

    import jax

    from fitting.data import from_campaign
    from fitting.svi import fit_svi
    from fitting.transfer import (
        active_plan,
        few_shot,
        few_shot_cells,
        few_shot_transfer,
        node_tables,
        plan_information,
    )
    from models.covariate import CovariateSpanWarning

    setup = covariate_setup(reduced, cache=cache, seed=seed, log=log, repeats=repeats,
                             targets=targets, method=method, library=library,
                             model_path=model_path)
    size, cache, timed, cm = setup.size, setup.cache, setup.timed, setup.cm
    if shots:
        size["shots"] = tuple(int(n) for n in shots)
    if episodes is not None:
        size["n_episodes"] = int(episodes)
    kinds = ("strat_n", "act_n") + (("rob_n",) if tau_floor else ())
    rows = []
    names = (*TARGETS, *OUTSIDE, *WEAK)
    for name in size["targets"]:
        idx = names.index(name)
        camps = [timed("simulate", lambda f=f, idx=idx, name=name: simulate(
            name, 2000 + idx + 100 * f, size, cache)) for f in range(2)]
        c = target_covariates(name)
        far = name in OUTSIDE
        ks = camps[0]["stiffness"].values.astype(float)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", CovariateSpanWarning)
            tables = timed("plan", lambda c=c, far=far, ks=ks: node_tables(
                cm, c, stiffnesses=ks, seed=seed, extrapolate=far))
            # no more sweeps per cell than the training campaign holds trials
            plans = {n: timed("plan", lambda n=n, c=c, tables=tables: active_plan(
                cm, c, n, tables=tables, seed=seed, max_repeats=size["n_trials"]))
                for n in size["shots"]}
            robust = {}
            if tau_floor:
                wide = timed("plan", lambda c=c, far=far, ks=ks: node_tables(
                    cm, c, stiffnesses=ks, seed=seed, extrapolate=far,
                    tau_floor=tau_floor))
                robust = {n: timed("plan", lambda n=n, c=c, wide=wide: active_plan(
                    cm, c, n, tables=wide, seed=seed, max_repeats=size["n_trials"]))
                    for n in size["shots"]}
        for label, ps in (("active", plans), ("robust", robust)):
            for n, p in ps.items():
                log(f"{name}: {label} plan n = {n}: {p.counts()}, I = "
                    + ", ".join(f"{d} {v:.2f}" for d, v in p.information.items()) + " nats")
        runs = {"refit": []}
        draws = {f"{kind}{n}": [] for n in size["shots"] for kind in kinds}
        info = {f"{kind}{n}": [] for n in size["shots"] for kind in kinds}
        for f in range(2):
            train, test, key, evaluate = fold_setup(camps, f, seed + 17 * idx, size, timed)

            refit = timed("full fit", lambda train=train: fit_svi(from_campaign(train),
                                                                  seed=seed))
            runs["refit"].append(evaluate(refit))
            for n in size["shots"]:
                fold = {kind: [] for kind in kinds}
                for r in range(size["n_repeats"]):
                    kk = jax.random.fold_in(jax.random.PRNGKey(seed + 1000 * f + 17 * idx),
                                            1000 * n + r)
                    cals = {"strat_n": few_shot(train, n, kk,
                                                lateral_share=size["lateral_share"]),
                            "act_n": few_shot_cells(train, plans[n].cells,
                                                    jax.random.fold_in(kk, 7))}
                    if robust:
                        cals["rob_n"] = few_shot_cells(train, robust[n].cells,
                                                       jax.random.fold_in(kk, 7))
                    for kind, cal in cals.items():
                        with warnings.catch_warnings():
                            warnings.simplefilter("ignore", CovariateSpanWarning)
                            m = timed("transfer", lambda cal=cal, r=r, c=c, far=far:
                                      few_shot_transfer(cm, c, cal, seed=seed + r,
                                                        extrapolate=far))
                        fold[kind].append(evaluate(m))
                        info[f"{kind}{n}"].append(plan_information(tables, _cells_of(cal)))
                for kind, v in fold.items():
                    runs.setdefault(f"{kind}{n}", []).extend(v)
                    draws[f"{kind}{n}"].append([x["rmse_mm"] for x in v])
        ev = {k: summarise_runs(v) | {"rmse_folds_mm": [x["rmse_mm"] for x in v]}
              for k, v in runs.items()}
        den = ev["refit"]["rmse_folds_mm"]
        for k, d in draws.items():
            ratio, lo, hi = ratio_interval(d, den, seed=seed)
            ev[k] |= {"rmse_draws_mm": d, "ratio_to_refit": ratio,
                      "ratio_interval_90": [lo, hi],
                      "information_nats": {dd: float(np.mean([x[dd] for x in info[k]]))
                                           for dd in info[k][0]}}
        rows.append({"target": name, "description": (TARGETS | OUTSIDE | WEAK)[name][2],
                     "covariates": c, "results": ev,
                     "plans": {f"{lab}{n}": {"cells": [list(x) for x in p.cells],
                                             "gains_nats": list(p.gains),
                                             "counts": p.counts(),
                                             "information_nats": p.information,
                                             "resolved_at": p.resolved_at}
                               for lab, ps in (("", plans), ("robust", robust))
                               for n, p in ps.items()}})
        log(format_active_row(rows[-1], size["shots"]))
    out = {"reduced": bool(reduced), "sizes": {k: list(v) if isinstance(v, tuple) else v
                                               for k, v in size.items()},
           "features": setup.feature_impl, "simulator": simulator_fingerprint(),
           "method": method, "model": "file" if model_path else "library fit",
           "tau_floor": tau_floor,
           "tau_mean": {d: v["tau_mean"] for d, v in setup.fit_info.items()},
           "rows": rows, "timings_s": timed.timings,
           "total_s": time.perf_counter() - setup.t_start,
           "run": {"finished_utc": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
                   "cpus": os.cpu_count(), "load_1_5_15": list(os.getloadavg()),
                   "command": "benchmarks/eval_transfer.py " + " ".join(
                       a if not os.path.isabs(a) else Path(a).name for a in sys.argv[1:])}}
    # one file (sizes, targets and the command are written in it)
    return write_results("transfer_active", out, active_markdown(out), log)
