"""Issue 6 evaluation: few-shot transfer of the likelihoods to new simulated phantoms.

For a source phantom (the paper's Ecoflex 00-10, 25 mm, 16 mm nodules, 30 mm/s) and
target phantoms that differ from it, all simulated by ``jaxpalp.sim.campaign``:

(a) the source model as it is (fitted on a campaign of the source phantom), (b)
``fitting.transfer.transfer`` from n = 5, 10, 25, 50 labelled sweeps of the target
(``few_shot``: directions alternate, conditions cycle in a random order, stiffness levels
stratified over the range, trial uniform), (c) a full refit (``fitting.svi.fit_svi``) on
a whole campaign of the target. Each model then palpates the target in closed loop
(``closed_loop``: Algorithm 1 with the predictive tables, sensing by resampling simulated
prominences of a *held-out* campaign).

What the transfer starts from, as a lab with a small library of calibrated phantoms
would: the source phantom and the :data:`SOURCES` phantoms (one campaign each, one step
along each axis the targets vary on, never a target's value). By default the shared
shape is a model fitted on their pooled rows (``--shape pooled``; one campaign's
per-nodule biases are averaged out, and its closed loop as it is is reported as "pooled
library") and the population prior of the tissue parameters is learnt from them by
``fitting.transfer.learn_population`` (``--population learnt``: the joint hierarchical
fit by SVI; ``moments``; ``default``: the hand-set prior). The same shape and
population serve every target; nothing of a target is used before its few sweeps.

Noise of the ratio (the issue's target is a ratio of two noisy RMSEs):

- held out = another phantom of the target material: each target is simulated with two
  keys (other surface, other nodule sites). Within one campaign every trial of a
  condition sits over the same nodule and patch of surface, which biases that condition's
  prominences by as much as the material changes them (d4 - d6 gap 0.016 to 0.074 N
  longitudinally across campaigns); a parity split of one campaign lets a full refit
  learn those per-nodule biases and scores it on the same nodules. Two folds (fit on
  campaign f, palpate campaign 1 - f) average the two phantoms;
- common random numbers: in a fold, every model runs on the same episode key;
- ``n_repeats`` few-shot draws per fold and n (their sd is reported, and a bootstrap
  interval of the n = 25 ratio over them);
- ``n_episodes`` episodes per condition (200: sd over episode keys ~0.01 mm).

Writes benchmarks/results/transfer.md (and .json) and prints the table. Target of the
issue: from 25 sweeps, depth RMSE within 20 % of the full refit's.

    .venv/bin/python benchmarks/eval_transfer.py            # full (see SIZES)
    .venv/bin/python benchmarks/eval_transfer.py --reduced  # quick check
    .venv/bin/python benchmarks/eval_transfer.py --shape source --population default
                                                            # the earlier design
    .venv/bin/python benchmarks/eval_transfer.py --targets thick30 stiffer30 --repeats 3
    .venv/bin/python benchmarks/eval_transfer.py --covariate --cache DIR
                              # issue 19: zero-shot / few-shot with the covariate model
                              # (run_covariate; results/transfer_covariate.md)

Prominences: ``jaxpalp.signal.process`` when this tree has it (the one pipeline);
otherwise :func:`reference_features`, the paper's recipe with scipy and pybaselines
(Savitzky-Golay 501 / 3 at 10 kHz, AsLS baseline at 1 kHz over the sweeping period, the
prominence at the filtered force's maximum). The table says which was used.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import NamedTuple

import numpy as np

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
ECOFLEX_MU_KPA = 12.6

#: name -> (phantom_overrides, protocol_overrides, description)
TARGETS = {
    "softer30": ({"shear_modulus_kpa": 0.7 * ECOFLEX_MU_KPA}, {}, "silicone 30 % softer"),
    "stiffer30": ({"shear_modulus_kpa": 1.3 * ECOFLEX_MU_KPA}, {}, "silicone 30 % stiffer"),
    # the example is 20 mm, but a 20 mm layer cannot hold a 16 mm nodule 6 or 8 mm
    # deep (the simulator refuses depth > thickness - diameter = 4 mm): 30 mm instead
    "thick30": ({"thickness_mm": 30.0}, {}, "30 mm thick"),
    "nodule10": ({"nodule_diameter_mm": 10.0}, {}, "10 mm nodules"),
    "speed20": ({}, {"speed_mm_s": 20.0}, "20 mm/s sweeps"),
}
#: Source phantoms the population prior is learnt from (with the source itself), as a lab
#: would keep a small library of calibrated phantoms: one step along each axis the targets
#: vary on (shear modulus, thickness, nodule size, sweep speed), about halfway between the
#: source and a target and never a target's own value, so that the population's spread
#: says how far the tissue parameters move per change of that size, not where a target is.
SOURCES = {
    "softer15": ({"shear_modulus_kpa": 0.85 * ECOFLEX_MU_KPA}, {}, "silicone 15 % softer"),
    "stiffer15": ({"shear_modulus_kpa": 1.15 * ECOFLEX_MU_KPA}, {}, "silicone 15 % stiffer"),
    "thick27": ({"thickness_mm": 27.5}, {}, "27.5 mm thick"),
    "nodule13": ({"nodule_diameter_mm": 13.0}, {}, "13 mm nodules"),
    "speed25": ({}, {"speed_mm_s": 25.0}, "25 mm/s sweeps"),
}
#: Targets whose covariates lie outside the covariate library's span
#: (``fitting.transfer.library.LIBRARY_SPAN``), to show what extrapolation costs.
OUTSIDE = {
    "stiffer60": ({"shear_modulus_kpa": 1.6 * ECOFLEX_MU_KPA}, {},
                  "silicone 60 % stiffer (outside the library)"),
    "speed40": ({}, {"speed_mm_s": 40.0}, "40 mm/s sweeps (outside the library)"),
}
#: A target with weak nodules at the corner of the library's design span (its smallest
#: nodules in its thickest layer; just outside the range a 16-phantom hypercube draws):
#: where the lateral sweep at K_detect separates nodule from none worst.
WEAK = {
    "weak9": ({"nodule_diameter_mm": 9.0, "thickness_mm": 32.0}, {},
              "9 mm nodules, 32 mm thick (weak nodules)"),
}
SIZES = {
    False: {"n_trials": 6, "source_trials": 10, "stiffness_stride": 1, "n_episodes": 200,
            "n_repeats": 6, "shots": (5, 10, 25, 50), "lateral_share": 0.5, "n_draws": 32,
            "targets": tuple(TARGETS), "sources": tuple(SOURCES)},
    True: {"n_trials": 3, "source_trials": 4, "stiffness_stride": 3, "n_episodes": 40,
           "n_repeats": 2, "shots": (5, 25), "lateral_share": 0.5, "n_draws": 32,
           "targets": ("softer30", "nodule10"), "sources": ("softer15", "nodule13")},
}


#: Population priors :func:`run` can use: learnt from :data:`SOURCES` and the source
#: phantom by ``fitting.transfer.learn_population`` (the joint hierarchical fit by SVI,
#: "learnt", or per-tissue transfers summarised by moments), or ``default_population()``.
POPULATIONS = ("learnt", "moments", "default")
#: The shared shape the transfer keeps: the source phantom's model, or a model fitted on
#: the pool of the source and the :data:`SOURCES` phantoms (their nodule sites and
#: surfaces averaged: one campaign's per-nodule biases are not carried to every target).
SHAPES = ("source", "pooled")


def reference_features(recordings) -> dict[str, np.ndarray]:
    """Prominence per sweep with scipy / pybaselines (the paper's recipe).

    Args:
        recordings: a list of ``SweepRecording`` or one stacked recording (leading batch
            axis on its arrays), as ``jaxpalp.sim.campaign`` passes them.

    The sweeping period is where the probe moves along the sweep axis faster than half
    the commanded speed; the SG-filtered force there is decimated to 1 kHz (its -3 dB
    frequency is ~12.5 Hz) for the AsLS baseline (lam 1e11 at 1 kHz: a ~0.6 s time scale,
    longer than a nodule peak; p 0.01).
    """
    from pybaselines.whittaker import asls
    from scipy.signal import savgol_filter

    if isinstance(recordings, (list, tuple)):
        sweeps = [(r.direction, r.force_time, r.force, r.position_time, r.x, r.y,
                   r.commanded_speed_mm_per_s) for r in recordings]
    else:
        r = recordings
        force = np.asarray(r.force)
        n = force.shape[0]

        def per(a, i):
            a = np.asarray(a)
            return a[i] if a.ndim >= 1 and a.shape[0] == n and a.ndim > 0 else a

        sweeps = [(r.direction, per(r.force_time, i) if np.ndim(r.force_time) == 2 else
                   r.force_time, force[i],
                   per(r.position_time, i) if np.ndim(r.position_time) == 2 else
                   r.position_time, np.asarray(r.x)[i], np.asarray(r.y)[i],
                   float(np.ravel(r.commanded_speed_mm_per_s)[
                       i if np.size(r.commanded_speed_mm_per_s) == n else 0]))
                  for i in range(n)]
    out = {k: np.full(len(sweeps), np.nan) for k in
           ("prominence", "t_peak_s", "x_n_mm", "y_n_mm", "valid")}
    for i, (direction, t, f, tp, x, y, speed) in enumerate(sweeps):
        pos = np.asarray(y if direction == "lateral" else x, np.float64)
        tp = np.asarray(tp, np.float64)
        moving = np.abs(np.gradient(pos, tp)) > 0.5 * float(speed)
        if not np.any(moving):
            out["valid"][i] = 0.0
            continue
        t0, t1 = tp[np.flatnonzero(moving)[[0, -1]]]
        t = np.asarray(t, np.float64)
        fs = savgol_filter(np.asarray(f, np.float64), 501, 3)
        win = np.flatnonzero((t >= t0) & (t <= t1))[::10]
        fw = fs[win]
        base = asls(fw, lam=1e11, p=0.01, max_iter=5, tol=0)[0]
        j = int(np.argmax(fw))
        out["prominence"][i] = max(float(fw[j] - base[j]), 1e-6)
        out["t_peak_s"][i] = float(t[win[j]])
        out["valid"][i] = 1.0
    return out


@functools.lru_cache(maxsize=1)
def _features_fn():
    """(features_fn, description): the signal pipeline if it runs on a one-sweep campaign
    in this tree, else :func:`reference_features`."""
    import jax

    from jaxpalp.sim.campaign import campaign

    try:
        campaign(jax.random.PRNGKey(0), stiffnesses=(0.68,), conditions=("d4",), n_trials=1,
                 directions=("longitudinal",), progress=False)
        return None, "jaxpalp.signal (the campaign's default features)"
    except Exception as e:  # noqa: BLE001 - any failure of the pipeline: use the reference
        return reference_features, (f"scipy savgol_filter + pybaselines asls "
                                    f"(reference_features; the pipeline failed: "
                                    f"{type(e).__name__})")


def simulator_fingerprint() -> str:
    """A short hash of the simulator's and the signal pipeline's source files: a cached
    campaign is only reused by the code that made it."""
    import hashlib

    import jaxpalp

    root = Path(jaxpalp.__file__).resolve().parent
    h = hashlib.sha256()
    for sub in ("sim", "signal"):
        for f in sorted((root / sub).rglob("*.py")):
            h.update(f.relative_to(root).as_posix().encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:12]


def simulate(name: str, key_seed: int, size: dict, cache: Path, n_trials: int | None = None):
    """The campaign of one phantom (cached as netCDF under ``cache``, keyed by the
    phantom, the key, the size and :func:`simulator_fingerprint`)."""
    import jax

    from jaxpalp.grid import PAPER_STIFFNESSES
    from jaxpalp.sim.campaign import campaign
    from jaxpalp.sim.campaign_io import load_campaign, save_campaign

    n_trials = int(size["n_trials"] if n_trials is None else n_trials)
    ks = PAPER_STIFFNESSES[:: size["stiffness_stride"]]
    if 0.68 not in ks:
        ks = tuple(sorted({*ks, 0.68}))
    # the simulator carries K in float32: nudge the range's ends inwards by 1e-6 Nm/rad so
    # that float32(0.65) = 0.6499999... does not fall outside the probe's range
    ks = tuple(float(np.clip(k, 0.65 + 1e-6, 0.94 - 1e-6)) for k in ks)
    feats, _ = _features_fn()
    tag = f"{simulator_fingerprint()}{'' if feats is None else '_ref'}"
    path = cache / f"{name}_s{key_seed}_t{n_trials}_k{len(ks)}_{tag}.nc"
    if path.is_file():
        return load_campaign(path)
    ph, proto = ({}, {}) if name == "source" else (TARGETS | SOURCES | OUTSIDE | WEAK)[name][:2]
    res = campaign(jax.random.PRNGKey(key_seed), stiffnesses=ks, n_trials=n_trials,
                   phantom_overrides=ph, protocol_overrides=proto, features_fn=feats,
                   tissue=f"sim-{name}", progress=False,
                   # one batch per direction: the campaign must not depend on batching
                   batch_size=len(ks) * 5 * n_trials)
    cache.mkdir(parents=True, exist_ok=True)
    save_campaign(res.dataset, path)
    return res.dataset


def population_campaigns(size: dict, cache: Path) -> dict:
    """The campaigns of the population's source phantoms (:data:`SOURCES`), one each
    (keys 3000 + index: no target campaign shares one)."""
    return {name: simulate(name, 3000 + list(SOURCES).index(name), size, cache)
            for name in size["sources"]}


def _summary(runs: list[dict]) -> dict:
    """Mean of closed-loop results (one per fold, or per fold x draw)."""
    out = {k: float(np.mean([r[k] for r in runs])) for k in
           ("rmse_mm", "detection_rate", "false_positive_rate", "median_sweeps")}
    return out


def ratio_interval(n_rmse: list[list[float]], refit_rmse: list[float], *, n_boot: int = 4000,
                   level: float = 0.9, seed: int = 0) -> tuple[float, float, float]:
    """Ratio mean(transferred) / mean(refit) and a bootstrap interval.

    The few-shot draws are resampled within each fold (with replacement); the folds'
    refits are fixed (their spread is reported by fold beside it).

    Args:
        n_rmse: per fold, the RMSE of each few-shot draw (mm).
        refit_rmse: per fold, the full refit's RMSE (mm).

    Returns:
        (ratio, low, high).
    """
    rng = np.random.default_rng(seed)
    draws = [np.asarray(d, float) for d in n_rmse]
    den = float(np.mean(refit_rmse))
    ratio = float(np.mean([d.mean() for d in draws])) / den
    boot = np.mean([d[rng.integers(0, d.size, (n_boot, d.size))].mean(axis=1)
                    for d in draws], axis=0) / den
    a = (1 - level) / 2
    return ratio, float(np.quantile(boot, a)), float(np.quantile(boot, 1 - a))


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
    _, feature_impl = _features_fn()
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
            train, test, key, evaluate = _fold(camps, f, seed + 17 * idx, size, timed)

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
        ev = {k: _summary(v) for k, v in runs.items()}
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


def _fold(camps, f: int, seed: int, size: dict, timed):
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


def write_results(stem: str, out: dict, md: str, log=print) -> dict:
    """``results/STEM.md`` and ``results/STEM.json``; the table to ``log``; ``out``."""
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / f"{stem}.md").write_text(md)
    (RESULTS / f"{stem}.json").write_text(json.dumps(out, indent=1))
    log(md)
    return out


def format_row(row: dict, shots) -> str:
    ev = row["results"]
    cells = [f"{row['target']}: source {ev['source']['rmse_mm']:.2f}"]
    cells += [f"n{n} {ev[f'n{n}']['rmse_mm']:.2f}" for n in shots]
    cells.append(f"refit {ev['refit']['rmse_mm']:.2f} mm")
    if "n25" in ev:
        cells.append(f"n25/refit {ev['n25']['ratio_to_refit']:.2f}")
    return ", ".join(cells)


def _population_text(out: dict) -> str:
    pop = out.get("population") or {}
    if pop.get("kind", "default") == "default":
        return "Population prior of the tissue parameters: the hand-set default."
    names = [SOURCES[n][2] for n in pop["sources"]]
    how = ("the joint hierarchical fit, SVI" if pop["kind"] == "learnt" else
           "per-tissue transfers summarised by moments")
    return (f"Population prior of the tissue parameters: learnt (learn_population, "
            f"{how}) from "
            f"the source phantom and {len(names)} other source phantoms ("
            f"{', '.join(names)}; one campaign each, none a target's value), the same "
            f"for every target{_tails(pop)}.")


def _shape_text(out: dict) -> str:
    if out.get("shape", "source") == "source":
        return "Shared shape of the transfer: the source model's. "
    return ("Shared shape of the transfer: a model fitted on the pooled source phantoms "
            "(the population's library; its closed loop as it is: 'pooled library'). ")


def _tails(pop: dict) -> str:
    dfs = {v.get("df") for v in pop.get("by_direction", {}).values()}
    if dfs in (set(), {None}):
        return ""
    return ", with Student-t tails (df " + ", ".join(f"{v:g}" for v in sorted(dfs)) + ")"


def to_markdown(out: dict) -> str:
    shots = out["sizes"]["shots"]
    s = out["sizes"]
    lib = any("library" in r["results"] for r in out["rows"])
    head = (["target", "source"] + (["pooled library"] if lib else [])
            + [f"n = {n}" for n in shots] + ["full refit", "n=25 / refit [90 %]"])
    lines = [
        f"Depth RMSE (mm) / detection rate / false-positive rate, closed loop "
        f"({s['n_episodes']} episodes per condition: nodule at 2, 4, 6, 8 mm and none). "
        f"Each target is simulated twice (two keys: other surface, other nodule sites; "
        f"{s['n_trials']} trials per cell each); fold f fits on campaign f and palpates "
        f"the other, every model of a fold on the same episode key; the figures are means "
        f"over the 2 folds (transferred: and over {s['n_repeats']} few-shot draws per "
        f"fold, +- the sd over draws). Source model: fitted on a {s['source_trials']}-"
        f"trial campaign of the source phantom. Few-shot sweeps: "
        f"{100 * s['lateral_share']:.0f} % lateral, conditions cycling, stiffness levels "
        f"stratified; SVI with the full-covariance guide; predictive tables of "
        f"{s['n_draws']} posterior draws for every model. {_population_text(out)} "
        f"{_shape_text(out)}"
        f"Interval: bootstrap over the "
        f"draws. Prominences by "
        f"{out['features']}; simulator {out.get('simulator', '?')}.",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]

    def cell(r):
        sd = r.get("rmse_sd_over_draws_mm")
        spread = f" +- {sd:.2f}" if sd is not None and np.isfinite(sd) else ""
        return (f"{r['rmse_mm']:.2f}{spread} / {100 * r['detection_rate']:.0f} % / "
                f"{100 * r['false_positive_rate']:.0f} %")

    for row in out["rows"]:
        ev = row["results"]
        if "n25" in ev:
            r = ev["n25"]
            lo, hi = r["ratio_interval_90"]
            verdict = "met" if r["ratio_to_refit"] <= 1.2 else "missed"
            ratio = f"{r['ratio_to_refit']:.2f} [{lo:.2f}, {hi:.2f}] ({verdict})"
        else:
            ratio = "-"
        refit = cell(ev["refit"]) + " (folds " + ", ".join(
            f"{v:.2f}" for v in ev["refit"]["rmse_folds_mm"]) + ")"
        lines.append("| " + " | ".join(
            [row["description"], cell(ev["source"])]
            + ([cell(ev["library"])] if lib else []) + [cell(ev[f"n{n}"]) for n in shots]
            + [refit, ratio]) + " |")
    t = out["timings_s"]
    lines += ["", "Wall time (s): " + ", ".join(f"{k} {v:.0f}" for k, v in t.items())
              + f", total {out['total_s']:.0f}."]
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------------------
# Issue 19: the covariate-conditioned likelihood (zero-shot and few-shot with covariates)
# ---------------------------------------------------------------------------------------

#: Sizes of the covariate evaluation: the library (phantoms drawn by a Latin hypercube over
#: ``fitting.transfer.LIBRARY_SPAN``, few trials each: the pool is what informs the
#: covariates' effect), the targets' campaigns, the few-shot draws.
COV_SIZES = {
    False: {"library": 16, "library_trials": 2, "library_stride": 2, "source_trials": 6,
            "source_stride": 1, "degree": 1, "n_trials": 6, "stiffness_stride": 1,
            "n_episodes": 200, "n_repeats": 4, "shots": (25,), "lateral_share": 0.5,
            "n_draws": 32, "nodes": 32, "targets": (*TARGETS, *OUTSIDE, *WEAK)},
    True: {"library": 6, "library_trials": 1, "library_stride": 3, "source_trials": 2,
           "source_stride": 3, "degree": 1, "n_trials": 3, "stiffness_stride": 3,
           "n_episodes": 40, "n_repeats": 1, "shots": (25,), "lateral_share": 0.5,
           "n_draws": 32, "nodes": 32, "targets": ("softer30", "stiffer60")},
}


def target_covariates(name: str) -> dict:
    """The known covariates of a target by direction (its overrides, the simulator's
    defaults elsewhere): what its phantom map and protocol would say."""
    from fitting.transfer import library_covariates

    ph, proto = (TARGETS | OUTSIDE | WEAK)[name][:2]
    return library_covariates({"phantom": ph, "protocol": proto})


def _phi_shift(model, zs_prior) -> dict:
    """How far a few-shot posterior moved each tissue parameter from the covariate
    prediction, in prior sds (per direction, mean over the draws' posterior means)."""
    out = {}
    for d, info in model.meta["fit_info"]["transfer"].items():
        p = zs_prior[d]
        out[d] = ((np.asarray(info["phi_mean"]) - np.asarray(p.loc))
                  / np.asarray(p.scale)).tolist()
    return out


class _CovariateSetup(NamedTuple):
    """What every covariate evaluation starts from (:func:`_covariate_setup`)."""

    size: dict
    cache: Path
    feature_impl: str
    t_start: float
    timed: Timer
    design: list
    shape: object
    cm: object
    fit_info: dict


def _covariate_setup(reduced: bool, *, cache, seed: int, log, repeats: int | None,
                     targets: tuple[str, ...] | None, method: str,
                     library: int | None, model_path=None) -> _CovariateSetup:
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
    feats, feature_impl = _features_fn()
    tag = f"_{simulator_fingerprint()}{'' if feats is None else '_ref'}"
    t_start = time.perf_counter()
    timed = Timer()

    if model_path is not None:
        from fitting.transfer import load_covariate_model

        cm = timed("library fit", lambda: load_covariate_model(model_path))
        log(f"covariate model loaded from {model_path}")
        return _CovariateSetup(size, cache, feature_impl, t_start, timed, [], cm.shape, cm,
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
    return _CovariateSetup(size, cache, feature_impl, t_start, timed, design, shape, cm,
                           fit_info)


def run_covariate(reduced: bool = False, *, cache: str | os.PathLike | None = None,
                  seed: int = 0, log=print, repeats: int | None = None,
                  targets: tuple[str, ...] | None = None, method: str = "svi",
                  library: int | None = None) -> dict:
    """Issue 19: zero-shot and few-shot (n = 25) with the covariate model against a full
    refit, on the five targets and the two :data:`OUTSIDE` the library's span.

    The covariate model (``fitting.transfer.fit_covariate_model``) is fitted once on a
    simulated library (``library_design`` / ``simulate_library``; none of it a target
    campaign), on the shape of a model fitted on the library's pooled rows. Per target and
    fold (the two-campaign design of :func:`run`): the full refit, the pooled library as
    it is (no covariates), the zero-shot model from the target's covariates alone, the
    few-shot transfer with covariates (n sweeps) and today's few-shot transfer of the same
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

    setup = _covariate_setup(reduced, cache=cache, seed=seed, log=log, repeats=repeats,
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
            train, test, key, evaluate = _fold(camps, f, seed + 17 * idx, size, timed)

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
        ev = {k: _summary(v) | {"rmse_folds_mm": [x["rmse_mm"] for x in v]}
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
    """Issue 19: the active few-shot plan (``fitting.transfer.active_plan``) against
    today's stratified draws (``few_shot``), both with the covariate model's prior.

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

    setup = _covariate_setup(reduced, cache=cache, seed=seed, log=log, repeats=repeats,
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
            train, test, key, evaluate = _fold(camps, f, seed + 17 * idx, size, timed)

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
        ev = {k: _summary(v) | {"rmse_folds_mm": [x["rmse_mm"] for x in v]}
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


def format_active_row(row: dict, shots) -> str:
    ev = row["results"]
    cells = [f"{row['target']}: refit {ev['refit']['rmse_mm']:.3f} mm"]
    for n in shots:
        for kind in ("strat_n", "act_n", "rob_n"):
            r = ev.get(f"{kind}{n}")
            if r is not None:
                cells.append(f"{kind}{n} {r['rmse_mm']:.3f} ({r['ratio_to_refit']:.2f}x)")
    return ", ".join(cells)


def active_markdown(out: dict) -> str:
    s = out["sizes"]
    shots = s["shots"]
    floor = out.get("tau_floor")
    kinds = {"strat_n": "stratified", "act_n": "active"} | (
        {"rob_n": f"robust active (tau floor {floor:g} s)"} if floor else {})
    head = ["target", "full refit"]
    for n in shots:
        for label in kinds.values():
            head += [f"n = {n} {label}", f"n = {n} {label} / refit [90 %]"]
        head += [f"I(F; node) n = {n}: {' / '.join(kinds.values())} (nats, lat. + long.)",
                 f"active plan n = {n} (lat. / long.)"]
    lines = [
        "Issue 19: the active few-shot plan (fitting.transfer.active_plan: greedy on the "
        "expected information about the latent tissue effect, from the covariates alone) "
        "against today's stratified draws (few_shot), both transferred with the covariate "
        "model's prior (few_shot_transfer). Depth RMSE (mm) / detection / false positives, "
        f"closed loop ({s['n_episodes']} episodes per condition), means over 2 folds (two "
        f"campaigns per target, {s['n_trials']} trials per cell; fit on one, palpate the "
        f"other, every model of a fold on the same episode key), {s['n_repeats']} draws "
        "per fold (the stratified draws are run_covariate's; the active plan is one design "
        "per target, its trials drawn at random per draw). Covariate model: "
        + ("a given file" if out.get("model") == "file" else
           f"fitted on {s['library']} library phantoms and the source phantom")
        + (". Robust active: planned as if every tissue parameter's latent sd were at "
           "least the given fraction of its unit s (models.hierarchical."
           "DEFAULT_POPULATION_SCALE), the transfer's prior unchanged" if floor else "")
        + ". I(F; node): the "
        "expected information of the design about the zero-shot model's latent-effect node "
        "(under the model's own spread; 64 nodes per direction: at most log 64 = 4.16 "
        f"nats each), plan_information. Prominences by {out['features']}; simulator "
        f"{out['simulator']}.",
        "",
        f"Run: {out['run']['finished_utc']} on {out['run']['cpus']} CPUs (load "
        + ", ".join(f"{v:.1f}" for v in out["run"]["load_1_5_15"])
        + f" at the end; 1, 5, 15 min), `{out['run']['command']}`; sizes: "
        f"{'reduced' if out['reduced'] else 'full'} COV_SIZES (targets' campaigns "
        f"{s['n_trials']} trials at every {s['stiffness_stride']}. level), shots "
        f"{', '.join(map(str, shots))}.",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]

    def cell(r):
        return _rmse_cell(r, 3)

    for row in out["rows"]:
        ev = row["results"]
        cells = [row["description"], cell(ev["refit"]) + " (folds " + ", ".join(
            f"{v:.3f}" for v in ev["refit"]["rmse_folds_mm"]) + ")"]
        for n in shots:
            for kind in kinds:
                r = ev[f"{kind}{n}"]
                lo, hi = r["ratio_interval_90"]
                cells += [cell(r), f"{r['ratio_to_refit']:.2f} [{lo:.2f}, {hi:.2f}]"]
            cells.append(" / ".join(" + ".join(f"{v:.2f}" for v in ev[f"{k}{n}"][
                "information_nats"].values()) for k in kinds))
            cells.append(" / ".join(" / ".join(str(v) for v in row["plans"][f"{lab}{n}"][
                "counts"].values()) for lab in ("", "robust") if f"{lab}{n}" in row["plans"]))
        lines.append("| " + " | ".join(cells) + " |")
    t = out["timings_s"]
    lines += ["", "Wall time (s): " + ", ".join(f"{k} {v:.0f}" for k, v in t.items())
              + f", total {out['total_s']:.0f}."]
    return "\n".join(lines) + "\n"


def format_covariate_row(row: dict, shots) -> str:
    ev = row["results"]
    cells = [f"{row['target']}: zero-shot {ev['zero_shot']['rmse_mm']:.2f}"]
    cells += [f"cov n{n} {ev[f'cov_n{n}']['rmse_mm']:.2f}" for n in shots]
    cells += [f"plain n{n} {ev[f'plain_n{n}']['rmse_mm']:.2f}" for n in shots]
    cells.append(f"refit {ev['refit']['rmse_mm']:.2f} mm")
    cells.append(f"zero/refit {ev['zero_shot']['ratio_to_refit']:.2f}")
    return ", ".join(cells)


_PHI_NAMES = ("offset", "log_gain", "stiffness_slope", "log_noise", "nn_offset",
              "nn_stiffness_slope", "nn_log_noise")


def _lacking(row: dict) -> str:
    """The tissue parameter the covariates mispredict most (largest few-shot shift from
    the zero-shot prior, in prior sds), per direction."""
    parts = []
    for d, z in row.get("phi_shift_in_prior_sd", {}).items():
        j = int(np.argmax(np.abs(z)))
        parts.append(f"{d[:3]}. {_PHI_NAMES[j]} {z[j]:+.1f} sd")
    return "; ".join(parts) or "-"


def _rmse_cell(r: dict, digits: int) -> str:
    """'RMSE +- sd over the draws / detection / false positives' of one model's results."""
    sd = None
    if "rmse_draws_mm" in r and np.size(r["rmse_draws_mm"]) > 1:
        sd = float(np.std(np.concatenate(r["rmse_draws_mm"]), ddof=1))
    spread = f" +- {sd:.{digits}f}" if sd is not None else ""
    return (f"{r['rmse_mm']:.{digits}f}{spread} / {100 * r['detection_rate']:.0f} % / "
            f"{100 * r['false_positive_rate']:.0f} %")


def covariate_markdown(out: dict) -> str:
    s = out["sizes"]
    shots = s["shots"]
    lib = out["library"]
    head = (["target", "zero-shot", "zero / refit"]
            + [f"n = {n} with covariates" for n in shots]
            + [f"n = {n} / refit [90 %]" for n in shots]
            + [f"n = {n} without covariates" for n in shots]
            + ["pooled library, no covariates", "full refit", "largest few-shot shift"])
    lines = [
        f"Issue 19: the covariate-conditioned likelihood (degree {s.get('degree', 2)} per "
        f"covariate). Depth RMSE (mm) / detection rate / "
        f"false-positive rate, closed loop ({s['n_episodes']} episodes per condition: "
        f"nodule at 2, 4, 6, 8 mm and none), means over 2 folds (two campaigns per target, "
        f"{s['n_trials']} trials per cell; fit on one, palpate the other, every model of a "
        f"fold on the same episode key). Covariate model: fitted by "
        f"{out.get('method', 'svi').upper()} on a library of {s['library']} simulated "
        f"phantoms and the source phantom ({s.get('source_trials', '?')} trials per "
        f"cell; the paper's 25 mm, 16 mm nodules, 30 mm/s) (Latin hypercube over modulus, "
        f"thickness, nodule diameter, speed, "
        f"indentation, and the unknown friction and surface roughness; "
        f"{s['library_trials']} trials per cell at every {s['library_stride']}"
        f"{'nd' if s['library_stride'] == 2 else 'rd'} stiffness level), on the shape of a "
        f"model fitted on the library's pooled rows. Zero-shot: the target's covariates "
        f"alone, the latent tissue effect integrated as a mixture over {s['nodes']} "
        f"scrambled-Sobol nodes. n = {', '.join(map(str, shots))}: "
        f"{s['n_repeats']} few-shot draws per fold (+- sd over draws), with covariates "
        f"(the covariate model's population prior) and without (the same shape, the "
        f"hand-set prior). Targets of the issue: zero-shot within 1.5x of the refit's RMSE, "
        f"n = 25 within 1.1x. 'Largest few-shot shift': the tissue parameter the n = 25 "
        f"posterior moved furthest from the covariates' prediction, in prior sds (what the "
        f"covariates mispredict for that target). Library span: "
        + "; ".join(f"{d}: " + ", ".join(f"{n} [{a:g}, {b:g}]" for n, a, b in zip(
            v["names"], v["lo"], v["hi"], strict=True)) for d, v in
            list(lib["covariates"].items())[:1])
        + ". Latent effect sd (tau, mean): "
        + "; ".join(f"{d} {np.round(v, 2).tolist()}" for d, v in lib["tau_mean"].items())
        + f". Prominences by {out['features']}; simulator {out['simulator']}.",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]

    def cell(r):
        return _rmse_cell(r, 2)

    for row in out["rows"]:
        ev = row["results"]
        z = ev["zero_shot"]["ratio_to_refit"]
        desc = row["description"] + (f" (outside: {', '.join(row['outside_span'])})"
                                     if row["outside_span"] else "")
        cells = [desc, cell(ev["zero_shot"]),
                 f"{z:.2f} ({'met' if z <= 1.5 else 'missed'})"]
        cells += [cell(ev[f"cov_n{n}"]) for n in shots]
        for n in shots:
            r = ev[f"cov_n{n}"]
            lo, hi = r["ratio_interval_90"]
            cells.append(f"{r['ratio_to_refit']:.2f} [{lo:.2f}, {hi:.2f}] "
                         f"({'met' if r['ratio_to_refit'] <= 1.1 else 'missed'})")
        cells += [cell(ev[f"plain_n{n}"]) + f" ({ev[f'plain_n{n}']['ratio_to_refit']:.2f}x)"
                  for n in shots]
        cells += [cell(ev["library"]) + f" ({ev['library']['ratio_to_refit']:.2f}x)",
                  cell(ev["refit"]) + " (folds " + ", ".join(
                      f"{v:.2f}" for v in ev["refit"]["rmse_folds_mm"]) + ")",
                  _lacking(row)]
        lines.append("| " + " | ".join(cells) + " |")
    t = out["timings_s"]
    lines += ["", "Wall time (s): " + ", ".join(f"{k} {v:.0f}" for k, v in t.items())
              + f", total {out['total_s']:.0f}."]
    if out.get("note"):
        lines += ["", out["note"]]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reduced", action="store_true", help="small campaigns, two targets")
    ap.add_argument("--cache", default=None, help="campaign cache folder")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeats", type=int, default=None,
                    help="few-shot draws per fold and n (default: SIZES; fewer is faster "
                         "and noisier)")
    ap.add_argument("--population", choices=POPULATIONS, default="learnt",
                    help="population prior of the tissue parameters: learnt from the "
                         "source phantoms (SOURCES, the default) or the hand-set default")
    ap.add_argument("--df", default=None,
                    help="Student-t tails of the learnt population: a number or 'auto' "
                         "(sources - 1); default normal")
    ap.add_argument("--shape", choices=SHAPES, default="pooled",
                    help="shared shape of the transfer: the source model or a fit on the "
                         "pooled source phantoms")
    ap.add_argument("--targets", nargs="+", default=None, choices=(*TARGETS, *OUTSIDE, *WEAK),
                    help="only these targets (results written with their names appended; "
                         "the OUTSIDE ones with --covariate only)")
    ap.add_argument("--covariate", action="store_true",
                    help="issue 19: zero-shot and few-shot with the covariate model "
                         "(writes results/transfer_covariate*.md)")
    ap.add_argument("--method", choices=("svi", "nuts"), default="svi",
                    help="with --covariate: how the covariate model is fitted")
    ap.add_argument("--library", type=int, default=None,
                    help="with --covariate: library phantoms (default: COV_SIZES)")
    ap.add_argument("--few-shot-plan", choices=("stratified", "active"), default="stratified",
                    help="with --covariate: 'active' compares the active few-shot plan with "
                         "the stratified draws (writes results/transfer_active*.md)")
    ap.add_argument("--shots", type=int, nargs="+", default=None,
                    help="with --few-shot-plan active: the n to compare (default 25)")
    ap.add_argument("--episodes", type=int, default=None,
                    help="with --few-shot-plan active: episodes per condition (default: "
                         "COV_SIZES)")
    ap.add_argument("--covariate-model", default=None, metavar="COV.nc",
                    help="with --few-shot-plan active: this covariate model instead of the "
                         "library fit")
    ap.add_argument("--plan-tau-floor", type=float, default=None, metavar="F",
                    help="with --few-shot-plan active: also the robust plan, planned as if "
                         "every latent sd were at least F x its unit")
    a = ap.parse_args(argv)
    if a.covariate and a.few_shot_plan == "active":
        run_active(a.reduced, cache=a.cache, seed=a.seed,
                   log=lambda m: print(m, file=sys.stderr), repeats=a.repeats,
                   targets=a.targets, method=a.method, library=a.library, shots=a.shots,
                   episodes=a.episodes, model_path=a.covariate_model,
                   tau_floor=a.plan_tau_floor)
        return 0
    if a.covariate:
        run_covariate(a.reduced, cache=a.cache, seed=a.seed,
                      log=lambda m: print(m, file=sys.stderr), repeats=a.repeats,
                      targets=a.targets, method=a.method, library=a.library)
        return 0
    run(a.reduced, cache=a.cache, seed=a.seed, log=lambda m: print(m, file=sys.stderr),
        repeats=a.repeats, population=a.population, targets=a.targets,
        df=a.df if a.df in (None, "auto") else float(a.df), shape=a.shape)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
