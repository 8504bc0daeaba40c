"""The transfer evaluation's campaigns: simulated once per (phantom, key, size) and kept in
a cache folder keyed by the simulator's fingerprint, with the prominences of the one signal
pipeline (or the paper's recipe with scipy and pybaselines where the tree has none)."""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
from transfer_config import OUTSIDE, SOURCES, TARGETS, WEAK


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
def features_fn():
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
    feats, _ = features_fn()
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


def target_covariates(name: str) -> dict:
    """The known covariates of a target by direction (its overrides, the simulator's
    defaults elsewhere): what its phantom map and protocol would say."""
    from fitting.transfer import library_covariates

    ph, proto = (TARGETS | OUTSIDE | WEAK)[name][:2]
    return library_covariates({"phantom": ph, "protocol": proto})
