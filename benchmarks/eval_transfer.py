"""Issue 6 evaluation: few-shot transfer of the likelihoods to new simulated phantoms.

For a source phantom (the paper's Ecoflex 00-10, 25 mm, 16 mm nodules, 30 mm/s) and
target phantoms that differ from it, all simulated by ``jaxpalp.sim.campaign``:

(a) the source model as it is, (b) ``fitting.transfer.transfer`` from n = 5, 10, 25, 50
labelled sweeps of the target (``few_shot``: directions alternate, conditions cycle in a
random order, stiffness and trial uniform), (c) a full refit (``fitting.svi.fit_svi``) on
the target's whole training half. Each model then palpates the target in closed loop
(``closed_loop``: Algorithm 1 with the predictive tables, sensing by resampling the
*held-out* half of the target's simulated prominences; trials split by parity). The
transferred rows are the median over ``n_repeats`` independent few-shot draws.

Writes benchmarks/results/transfer.md (and .json) and prints the table. Target of the
issue: from 25 sweeps, depth RMSE within 20 % of the full refit's.

    .venv/bin/python benchmarks/eval_transfer.py            # full (see SIZES)
    .venv/bin/python benchmarks/eval_transfer.py --reduced  # quick check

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
SIZES = {
    False: {"n_trials": 10, "stiffness_stride": 1, "n_episodes": 100, "n_repeats": 3,
            "shots": (5, 10, 25, 50), "targets": tuple(TARGETS)},
    True: {"n_trials": 4, "stiffness_stride": 3, "n_episodes": 40, "n_repeats": 1,
           "shots": (5, 25), "targets": ("softer30", "nodule10")},
}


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


def simulate(name: str, key_seed: int, size: dict, cache: Path):
    """The campaign of one phantom (cached as netCDF under ``cache``)."""
    import jax

    from jaxpalp.grid import PAPER_STIFFNESSES
    from jaxpalp.sim.campaign import campaign, load_campaign, save_campaign

    ks = PAPER_STIFFNESSES[:: size["stiffness_stride"]]
    if 0.68 not in ks:
        ks = tuple(sorted({*ks, 0.68}))
    # the simulator carries K in float32: nudge the range's ends inwards by 1e-6 Nm/rad so
    # that float32(0.65) = 0.6499999... does not fall outside the probe's range
    ks = tuple(float(np.clip(k, 0.65 + 1e-6, 0.94 - 1e-6)) for k in ks)
    path = cache / f"{name}_t{size['n_trials']}_k{len(ks)}.nc"
    if path.is_file():
        return load_campaign(path)
    ph, proto = ({}, {}) if name == "source" else TARGETS[name][:2]
    feats, _ = _features_fn()
    res = campaign(jax.random.PRNGKey(key_seed), stiffnesses=ks, n_trials=size["n_trials"],
                   phantom_overrides=ph, protocol_overrides=proto, features_fn=feats,
                   tissue=f"sim-{name}", progress=False,
                   # one batch per direction: the campaign must not depend on batching
                   batch_size=len(ks) * 5 * size["n_trials"])
    cache.mkdir(parents=True, exist_ok=True)
    save_campaign(res.dataset, path)
    return res.dataset


def run(reduced: bool = False, *, cache: str | os.PathLike | None = None, seed: int = 0,
        log=print) -> dict:
    """Run the evaluation; write the markdown / JSON results; return them as a dict."""
    import jax

    from fitting.data import from_campaign
    from fitting.svi import fit_svi
    from fitting.transfer import closed_loop, few_shot, split_trials, transfer

    size = SIZES[bool(reduced)]
    cache = Path(cache) if cache else Path(tempfile.gettempdir()) / "jaxpalp_transfer_cache"
    _, feature_impl = _features_fn()
    t_start = time.perf_counter()
    timings = {}

    def timed(label, fn):
        t0 = time.perf_counter()
        out = fn()
        timings[label] = timings.get(label, 0.0) + time.perf_counter() - t0
        return out

    src_ds = timed("simulate", lambda: simulate("source", 1000, size, cache))
    src_train, _ = split_trials(src_ds)
    source = timed("full fit", lambda: fit_svi(from_campaign(src_train), seed=seed,
                                               name="sim-source"))
    log(f"source fitted ({len(from_campaign(src_train))} rows)")
    rows = []
    for ti, name in enumerate(size["targets"]):
        ds = timed("simulate", lambda name=name, ti=ti: simulate(name, 2000 + ti, size, cache))
        train, test = split_trials(ds)
        key = jax.random.PRNGKey(seed + 17 * ti)
        ev = {}

        def evaluate(model, label, k, test=test, key=key):
            return timed("closed loop", lambda: closed_loop(
                model, test, jax.random.fold_in(key, k), n_episodes=size["n_episodes"]))

        ev["source"] = evaluate(source, "source", 0)
        refit = timed("full fit", lambda train=train: fit_svi(from_campaign(train), seed=seed))
        ev["refit"] = evaluate(refit, "refit", 1)
        for n in size["shots"]:
            reps = []
            for r in range(size["n_repeats"]):
                kk = jax.random.fold_in(key, 1000 * n + r)
                cal = few_shot(train, n, kk)
                m = timed("transfer", lambda cal=cal, r=r: transfer(source, cal, seed=seed + r))
                reps.append(evaluate(m, f"n{n}", 10_000 + 100 * n + r))
            ev[f"n{n}"] = {k: float(np.median([x[k] for x in reps])) for k in
                           ("rmse_mm", "detection_rate", "false_positive_rate",
                            "median_sweeps")}
            ev[f"n{n}"]["rmse_all_mm"] = [x["rmse_mm"] for x in reps]
        rows.append({"target": name, "description": TARGETS[name][2], "results": ev})
        log(format_row(rows[-1], size["shots"]))
    out = {"reduced": bool(reduced), "sizes": {k: list(v) if isinstance(v, tuple) else v
                                               for k, v in size.items()},
           "features": feature_impl, "rows": rows, "timings_s": timings,
           "total_s": time.perf_counter() - t_start}
    md = to_markdown(out)
    RESULTS.mkdir(parents=True, exist_ok=True)
    suffix = "_reduced" if reduced else ""
    (RESULTS / f"transfer{suffix}.md").write_text(md)
    (RESULTS / f"transfer{suffix}.json").write_text(json.dumps(out, indent=1))
    log(md)
    return out


def format_row(row: dict, shots) -> str:
    ev = row["results"]
    cells = [f"{row['target']}: source {ev['source']['rmse_mm']:.2f}"]
    cells += [f"n{n} {ev[f'n{n}']['rmse_mm']:.2f}" for n in shots]
    cells.append(f"refit {ev['refit']['rmse_mm']:.2f} mm")
    return ", ".join(cells)


def to_markdown(out: dict) -> str:
    shots = out["sizes"]["shots"]
    s = out["sizes"]
    head = ["target", "source"] + [f"n = {n}" for n in shots] + ["full refit",
                                                                 "n=25 / refit"]
    lines = [
        f"Depth RMSE (mm) / detection rate / false-positive rate, closed loop "
        f"({s['n_episodes']} episodes per condition: nodule at 2, 4, 6, 8 mm and none; "
        f"simulated campaigns of {s['n_trials']} trials per cell, half held out for "
        f"sensing; transferred: median of {s['n_repeats']} few-shot draws; prominences "
        f"by {out['features']}).",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]

    def cell(r):
        return (f"{r['rmse_mm']:.2f} / {100 * r['detection_rate']:.0f} % / "
                f"{100 * r['false_positive_rate']:.0f} %")

    for row in out["rows"]:
        ev = row["results"]
        ratio = (ev["n25"]["rmse_mm"] / ev["refit"]["rmse_mm"]) if "n25" in ev else float("nan")
        verdict = "met" if ratio <= 1.2 else "missed"
        lines.append("| " + " | ".join(
            [row["description"], cell(ev["source"])] + [cell(ev[f"n{n}"]) for n in shots]
            + [cell(ev["refit"]), f"{ratio:.2f} ({verdict})"]) + " |")
    t = out["timings_s"]
    lines += ["", "Wall time (s): " + ", ".join(f"{k} {v:.0f}" for k, v in t.items())
              + f", total {out['total_s']:.0f}."]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reduced", action="store_true", help="small campaigns, two targets")
    ap.add_argument("--cache", default=None, help="campaign cache folder")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    run(a.reduced, cache=a.cache, seed=a.seed, log=lambda m: print(m, file=sys.stderr))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
