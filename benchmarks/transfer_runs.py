"""The few-shot transfer experiment (:func:`run`): per target and fold, the source model,
transfers from n labelled sweeps and a full refit, each palpating a held-out campaign in
closed loop; and the fold set-up the other experiments share (:func:`fold_setup`)."""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

import numpy as np
from transfer_cache import features_fn, population_campaigns, simulate, simulator_fingerprint
from transfer_config import POPULATIONS, SHAPES, SIZES, TARGETS
from transfer_tables import format_row, to_markdown, write_results

from fitting.bootstrap import ratio_interval


def summarise_runs(runs: list[dict]) -> dict:
    """Mean of closed-loop results (one per fold, or per fold x draw)."""
    out = {k: float(np.mean([r[k] for r in runs])) for k in
           ("rmse_mm", "detection_rate", "false_positive_rate", "median_sweeps")}
    return out


def run(reduced: bool = False, *, cache: str | os.PathLike | None = None, seed: int = 0,
        log=print, repeats: int | None = None, population: str = "learnt", df=None,
        shape: str = "pooled",
        targets: tuple[str, ...] | None = None) -> dict:
    """Run the evaluation; write the markdown / JSON results; return them as a dict.

    Design (the noise of the ratio kept small): each target is simulated twice, with two
    keys (two phantoms of the same material: other surfaces, other nodule sites); fold f
    trains on campaign f (the few-shot draws and the full refit) and palpates campaign
    1 - f, as fitting.policy_study tests on "nodules not used for fitting". Within a fold
    every model is scored on the same episode key (common random numbers); the
    transferred rows average ``n_repeats`` few-shot draws per fold.
    """
    import jax

    from fitting.data import from_campaign
    from fitting.svi import fit_svi
    from fitting.transfer import few_shot, learn_population, transfer
    from models.calibration import concat

    if population not in POPULATIONS:
        raise ValueError(f"population: expected one of {POPULATIONS}, got {population!r}")
    if shape not in SHAPES:
        raise ValueError(f"shape: expected one of {SHAPES}, got {shape!r}")
    size = dict(SIZES[bool(reduced)])
    if repeats is not None:
        if int(repeats) < 1:
            raise ValueError(f"repeats: expected >= 1 few-shot draws per fold, got {repeats}")
        size["n_repeats"] = int(repeats)
    if targets:
        bad = [t for t in targets if t not in TARGETS]
        if bad:
            raise ValueError(f"targets: expected names in {tuple(TARGETS)}, got {bad}")
        size["targets"] = tuple(targets)
    cache = Path(cache) if cache else Path(tempfile.gettempdir()) / "jaxpalp_transfer_cache"
    _, feature_impl = features_fn()
    t_start = time.perf_counter()
    timed = Timer()
    timings = timed.timings

    src_ds = timed("simulate", lambda: simulate("source", 1000, size, cache,
                                                size["source_trials"]))
    source = timed("full fit", lambda: fit_svi(from_campaign(src_ds), seed=seed,
                                               name="sim-source"))
    log(f"source fitted ({len(from_campaign(src_ds))} rows)")
    pops, base = None, source  # base: the model whose shape the transfer keeps
    if population != "default" or shape == "pooled":
        src_camps = timed("simulate", lambda: population_campaigns(size, cache))
        library = [from_campaign(src_ds)] + [from_campaign(d) for d in src_camps.values()]
    if shape == "pooled":
        base = timed("full fit", lambda: fit_svi(concat(library), seed=seed,
                                                 name="sim-library"))
        log(f"shape fitted on the pooled library ({sum(map(len, library))} rows)")
    if population != "default":
        pops = timed("population", lambda: learn_population(
            base, library, seed=seed,
            method="svi" if population == "learnt" else population, df=df))
        for d, p in pops.items():
            log(f"population {d}: loc {np.round(p.loc, 3).tolist()}, "
                f"scale {np.round(p.scale, 3).tolist()}")
    rows = []
    for name in size["targets"]:
        idx = list(TARGETS).index(name)
        camps = [timed("simulate", lambda f=f, idx=idx, name=name: simulate(
            name, 2000 + idx + 100 * f, size, cache)) for f in range(2)]
        runs = {"source": [], "refit": []} | {f"n{n}": [] for n in size["shots"]}
        draws = {f"n{n}": [] for n in size["shots"]}
        for f in range(2):
            train, test, key, evaluate = fold_setup(camps, f, seed + 17 * idx, size, timed)

            runs["source"].append(evaluate(source))
            if shape == "pooled":
                runs.setdefault("library", []).append(evaluate(base))
            refit = timed("full fit", lambda train=train: fit_svi(from_campaign(train),
                                                                  seed=seed))
            runs["refit"].append(evaluate(refit))
            for n in size["shots"]:
                fold = []
                for r in range(size["n_repeats"]):
                    kk = jax.random.fold_in(jax.random.PRNGKey(seed + 1000 * f + 17 * idx),
                                            1000 * n + r)
                    cal = few_shot(train, n, kk, lateral_share=size["lateral_share"])
                    m = timed("transfer", lambda cal=cal, r=r: transfer(
                        base, cal, seed=seed + r, population=pops))
                    fold.append(evaluate(m))
                runs[f"n{n}"] += fold
                draws[f"n{n}"].append([x["rmse_mm"] for x in fold])
        ev = {k: summarise_runs(v) for k, v in runs.items()}
        for k in ("source", "refit", "library"):
            if k not in runs:
                continue
            ev[k]["rmse_folds_mm"] = [x["rmse_mm"] for x in runs[k]]
        for k, d in draws.items():
            ev[k]["rmse_draws_mm"] = d
            ev[k]["rmse_sd_over_draws_mm"] = float(np.std(np.concatenate(d), ddof=1)) \
                if np.size(d) > 1 else float("nan")
            ratio, lo, hi = ratio_interval(d, ev["refit"]["rmse_folds_mm"], seed=seed)
            ev[k] |= {"ratio_to_refit": ratio, "ratio_interval_90": [lo, hi],
                      "ratio_by_fold": [float(np.mean(a)) / b for a, b in
                                        zip(d, ev["refit"]["rmse_folds_mm"], strict=True)]}
        rows.append({"target": name, "description": TARGETS[name][2], "results": ev})
        log(format_row(rows[-1], size["shots"]))
    out = {"reduced": bool(reduced), "sizes": {k: list(v) if isinstance(v, tuple) else v
                                               for k, v in size.items()},
           "features": feature_impl, "simulator": simulator_fingerprint(), "rows": rows,
           "population": {"kind": population, "sources": list(size["sources"]) if pops
                          else [], "by_direction": {d: p.to_dict() for d, p in
                                                    (pops or {}).items()}},
           "shape": shape,
           "timings_s": timings, "total_s": time.perf_counter() - t_start}
    suffix = ("_reduced" if reduced else "") + ("" if population == "learnt" else
                                                 f"_{population}_population")
    if targets:
        suffix += "_" + "_".join(size["targets"])
    return write_results(f"transfer{suffix}", out, to_markdown(out), log)


class Timer:
    """``timed(label, fn)``: ``fn()``, its wall time added to ``timed.timings[label]`` (s)."""

    def __init__(self):
        self.timings: dict[str, float] = {}

    def __call__(self, label: str, fn):
        t0 = time.perf_counter()
        out = fn()
        self.timings[label] = self.timings.get(label, 0.0) + time.perf_counter() - t0
        return out


def fold_setup(camps, f: int, seed: int, size: dict, timed):
    """Fold f of a target's two campaigns: (training campaign, held-out campaign, the
    fold's episode key ``PRNGKey(seed + f)``, the same for every model (common random
    numbers), ``evaluate(model)``: its closed loop on the held-out campaign, timed)."""
    import jax

    from fitting.transfer import closed_loop

    train, test = camps[f], camps[1 - f]
    key = jax.random.PRNGKey(seed + f)

    def evaluate(model):
        return timed("closed loop", lambda: closed_loop(
            model, test, key, n_episodes=size["n_episodes"], n_draws=size["n_draws"]))

    return train, test, key, evaluate
