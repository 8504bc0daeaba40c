"""A calibration campaign over the line's offset from a nodule, simulated at trace level.

The paper's lateral campaign shifts its sweeps by 0 .. 20 mm along x; a survey needs the
whole offset axis, both directions: a sweep line passes a nodule at the offset u (mm) =
the line's fixed coordinate minus the nodule centre's (x for a lateral sweep, y for a
longitudinal one), and a survey cell takes from it the window observation of
:func:`jaxpalp.signal.peaks.window_observation`. This module runs, for every
(direction, stiffness, depth or "none", offset, trial), one sweep of ``OFFSET_SWEEP_MM`` with
the nodule somewhere in ``NODULE_ALONG_MM`` after the start (each trial at its own
site of one random surface), through the line profile, and returns the observations:

* ``nodule``: the window at the nodule (the query jittered by +-``cell_mm`` / 2 along the
  line, as a cell centre lies near, not on, the nodule), its F (N) and delta (mm);
* ``near``: a window ``NEAR_RANGE_MM`` along the line from the nodule (an empty cell
  beside one);
* ``none``: windows of the sweeps without a nodule (the background).

``models.offset.fit_offset_table`` turns them into the survey's likelihood
p_K(F | d, u) (:mod:`jaxpalp.survey.likelihood`). A lab runs the same protocol on its
rig with a phantom map (:func:`plan_offset_sweeps` lists the sweeps; ``jaxpalp calibrate
--protocol offsets`` runs them, :mod:`jaxpalp.lab.offset_protocol`), and
:func:`save_offset_observations` / :func:`load_offset_observations` keep the observations
as netCDF (schema ``jaxpalp.offset_campaign``, version 1: one row per window).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..grid import DIRECTIONS
from ..signal.params import SignalParams
from ..signal.peaks import line_profile_arrays, window_observation
from .campaign import _batched, _fold_keys
from .phantom import ecoflex_phantom, random_surface
from .probe import vlm_probe
from .protocol import default_protocol

#: Where along the sweep (mm from its start) the nodule lies: drawn uniformly in this
#: range, so the table holds the baseline's behaviour anywhere along a line.
NODULE_ALONG_MM = (24.0, 80.0)
#: Calibration sweep length (mm).
OFFSET_SWEEP_MM = 108.0
#: Offsets (mm) of the calibration per direction: lateral lines reach from ahead of the
#: tip edge to under the palm; longitudinal ones (symmetric in u) from 0 to the edge of
#: the tip's reach.
OFFSETS_MM = {"lateral": tuple(float(v) for v in np.arange(-24.0, 57.0, 4.0)),
              "longitudinal": tuple(float(v) for v in np.arange(0.0, 25.0, 2.0))}
CAL_DEPTHS_MM = (2.0, 4.0, 6.0, 8.0)
CAL_STIFFNESSES = (0.65, 0.68, 0.76, 0.94)
#: Along-line distance (mm) of the "near" windows from the nodule: (min, max).
NEAR_RANGE_MM = (6.0, 24.0)
#: Background windows per sweep without a nodule (mm from the start).
NONE_QUERIES_MM = (24.0, 44.0, 64.0, 84.0)
OBS_SCHEMA = "jaxpalp.offset_campaign"
OBS_SCHEMA_VERSION = 1
#: The per-window variables of the file (``OffsetObservations`` fields).
OBS_VARS = ("direction", "stiffness", "depth_mm", "offset_mm", "kind", "f_n", "delta_mm")


class OffsetObservations(NamedTuple):
    """The offset campaign's observations, flat arrays (one row per window).

    Attributes:
        direction: (n,) index into ``jaxpalp.grid.DIRECTIONS``.
        stiffness: (n,) Nm/rad.
        depth_mm: (n,) nodule depth, NaN for the background.
        offset_mm: (n,) the line's offset u from the nodule (mm; NaN background).
        kind: (n,) 0 nodule window, 1 near window, 2 background window.
        f_n: (n,) the window's F (N).
        delta_mm: (n,) where in the window the maximum lies, minus the query (mm).
        half_window_mm: the window half-width used.
        cell_mm: the cell size the query jitter stands for.
    """

    direction: np.ndarray
    stiffness: np.ndarray
    depth_mm: np.ndarray
    offset_mm: np.ndarray
    kind: np.ndarray
    f_n: np.ndarray
    delta_mm: np.ndarray
    half_window_mm: float
    cell_mm: float


def plan_offset_sweeps(n_trials: int, stiffnesses=CAL_STIFFNESSES, depths=CAL_DEPTHS_MM,
                       directions=DIRECTIONS) -> list[tuple[str, float, float, float, int]]:
    """Every sweep of the protocol: (direction, stiffness, depth (NaN: none), offset,
    trial)."""
    if not (isinstance(n_trials, int) and n_trials >= 1):
        raise ValueError(f"n_trials: expected an int >= 1, got {n_trials!r}")
    out = []
    for d in directions:
        for k in stiffnesses:
            for dep in depths:
                for u in OFFSETS_MM[d]:
                    out += [(d, float(k), float(dep), u, t) for t in range(n_trials)]
            out += [(d, float(k), float("nan"), float("nan"), t)
                    for t in range(n_trials * 2)]
    return out


def offset_campaign(key, *, n_trials: int = 8, stiffnesses=CAL_STIFFNESSES,
                    depths=CAL_DEPTHS_MM, directions=DIRECTIONS, half_window_mm: float = 6.0,
                    cell_mm: float = 2.0, batch_size: int = 64,
                    surface_rms_mm: float = 0.12, progress=None) -> OffsetObservations:
    """Run the offset protocol in simulation (deterministic for a key).

    Args:
        key: PRNG key (surface, sites, every sweep).
        n_trials: trials per (direction, stiffness, depth, offset); the background gets
            twice as many sweeps per (direction, stiffness).
        stiffnesses, depths, directions: the protocol's levels.
        half_window_mm: the survey's window half-width (mm).
        cell_mm: the survey's cell size (mm): the nodule query is jittered by +-half.
        batch_size: sweeps per vmapped simulator call.
        surface_rms_mm: the surface relief (mm).
        progress: a callable ``progress(done, total)`` or None.

    Returns:
        :class:`OffsetObservations`.
    """
    plan = plan_offset_sweeps(n_trials, stiffnesses, depths, directions)
    k_surf, k_site, k_sw, k_q = jax.random.split(key, 4)
    surface = random_surface(k_surf, size_mm=(1200.0, 1200.0), origin_mm=(-600.0, -600.0),
                             rms_mm=surface_rms_mm)
    base = ecoflex_phantom(surface=surface, nodule_depth_mm=[4.0], nodule_x_mm=[0.0],
                           nodule_y_mm=[0.0])
    rng = np.random.default_rng(int(np.asarray(jax.random.key_data(k_site)).ravel()[-1]))
    params = SignalParams()
    rows = []
    done = 0
    for direction in directions:
        sel = [p for p in plan if p[0] == direction]
        proto = default_protocol(direction, length_mm=OFFSET_SWEEP_MM)
        prof_fn = jax.jit(jax.vmap(lambda ft, f, pt, x, y, sp, _d=direction: line_profile_arrays(
            ft, f, pt, x, y, sp, direction=_d, params=params)))
        win_fn = jax.jit(jax.vmap(window_observation, in_axes=(0, 0, None)))
        ft = jnp.asarray(proto.force_time(), jnp.float32)
        pt = jnp.asarray(proto.position_time(), jnp.float32)
        for b0 in range(0, len(sel), batch_size):
            chunk = sel[b0:b0 + batch_size]
            n = len(chunk)
            pad = chunk + [chunk[-1]] * (batch_size - n)
            k = np.array([c[1] for c in pad])
            dep = np.array([c[2] for c in pad])
            u = np.array([c[3] for c in pad])
            present = np.isfinite(dep).astype(np.float32)
            site = rng.uniform(-450.0, 450.0, size=(batch_size, 2))
            sign = 1.0 if direction == "lateral" else -1.0
            along = rng.uniform(*NODULE_ALONG_MM, size=batch_size)
            if direction == "lateral":
                start = np.stack([site[:, 0] + np.nan_to_num(u), site[:, 1] - along], 1)
            else:
                # longitudinal offsets are symmetric: half the trials on each side
                side = np.where(np.arange(batch_size) % 2 == 0, 1.0, -1.0)
                start = np.stack([site[:, 0] + along,
                                  site[:, 1] + side * np.nan_to_num(u)], 1)
            ph = base._replace(
                nodule_depth_mm=jnp.asarray(np.nan_to_num(dep, nan=4.0)[:, None], jnp.float32),
                nodule_x_mm=jnp.asarray(site[:, :1], jnp.float32),
                nodule_y_mm=jnp.asarray(site[:, 1:], jnp.float32),
                nodule_radius_mm=jnp.broadcast_to(base.nodule_radius_mm, (batch_size, 1)),
                nodule_present=jnp.asarray(present[:, None]))
            probe = vlm_probe()
            pr = probe._replace(stiffness=jnp.asarray(k, jnp.float32))
            keys = _fold_keys(k_sw, jnp.asarray(done + np.arange(batch_size)))
            raw = _batched(keys, ph, pr, proto, jnp.asarray(start, jnp.float32))
            speed = jnp.full((batch_size,), proto.speed_mm_s, jnp.float32)
            prof = prof_fn(jnp.broadcast_to(ft, raw.force_n.shape), raw.force_n,
                           jnp.broadcast_to(pt, raw.x_mm.shape), raw.x_mm, raw.y_mm, speed)
            s_nod = site[:, 1] if direction == "lateral" else site[:, 0]
            jit = rng.uniform(-cell_mm / 2, cell_mm / 2, size=batch_size)
            near = rng.uniform(*NEAR_RANGE_MM, size=batch_size) * rng.choice([-1, 1],
                                                                               size=batch_size)
            s0 = site[:, 1] - along if direction == "lateral" else site[:, 0] + along
            nones = [s0 + sign * q for q in NONE_QUERIES_MM]
            queries = np.stack([s_nod + jit, s_nod + near] + nones, axis=1)
            obs = jax.tree.map(np.asarray, win_fn(prof, jnp.asarray(queries, jnp.float32),
                                                  half_window_mm))
            for i in range(n):
                di = DIRECTIONS.index(direction)
                if present[i]:
                    for j, kind in ((0, 0), (1, 1)):
                        if obs.covered[i, j]:
                            rows.append((di, k[i], dep[i], u[i], kind, obs.f_n[i, j],
                                         obs.delta_mm[i, j]))
                else:
                    for j in range(2, queries.shape[1]):
                        if obs.covered[i, j]:
                            rows.append((di, k[i], np.nan, np.nan, 2, obs.f_n[i, j],
                                         obs.delta_mm[i, j]))
            done += batch_size
            if progress is not None:
                progress(min(b0 + n, len(sel)), len(sel))
    a = np.asarray(rows, np.float64).reshape(-1, 7)
    return OffsetObservations(direction=a[:, 0].astype(int), stiffness=a[:, 1],
                              depth_mm=a[:, 2], offset_mm=a[:, 3], kind=a[:, 4].astype(int),
                              f_n=a[:, 5], delta_mm=a[:, 6],
                              half_window_mm=float(half_window_mm), cell_mm=float(cell_mm))


def save_offset_observations(obs: OffsetObservations, path, attrs: dict | None = None) -> None:
    """Write offset-campaign observations as netCDF (atomically; schema
    ``jaxpalp.offset_campaign``): one row per window, ``attrs`` as provenance."""
    import os
    from pathlib import Path

    import xarray as xr

    path = Path(path)
    ds = xr.Dataset({v: (("window",), np.asarray(getattr(obs, v))) for v in OBS_VARS},
                    attrs={"schema": OBS_SCHEMA, "schema_version": OBS_SCHEMA_VERSION,
                           "half_window_mm": float(obs.half_window_mm),
                           "cell_mm": float(obs.cell_mm),
                           "directions": ",".join(DIRECTIONS), **(attrs or {})})
    tmp = path.with_name(path.name + ".tmp")
    ds.to_netcdf(tmp, engine="h5netcdf")
    os.replace(tmp, path)


def load_offset_observations(path) -> OffsetObservations:
    """Read observations written by :func:`save_offset_observations`.

    Raises:
        FileNotFoundError: no such file.
        ValueError: not netCDF, or another schema (a ``jaxpalp.campaign`` of the
            prominence protocols, say) or version, or missing variables (named).
    """
    from pathlib import Path

    from ..io import open_netcdf

    path = Path(path)
    ds = open_netcdf(path, "offset campaign")
    if ds.attrs.get("schema") != OBS_SCHEMA:
        raise ValueError(f"{path}: schema: expected {OBS_SCHEMA!r} (the windows of `jaxpalp "
                         f"calibrate --protocol offsets --out`), got "
                         f"{ds.attrs.get('schema', 'none')!r}")
    if int(ds.attrs.get("schema_version", -1)) != OBS_SCHEMA_VERSION:
        raise ValueError(f"{path}: schema_version: expected {OBS_SCHEMA_VERSION}, got "
                         f"{ds.attrs.get('schema_version')}")
    missing = [v for v in OBS_VARS if v not in ds]
    if missing:
        raise ValueError(f"{path}: expected the variables {list(OBS_VARS)}, missing {missing}")
    g = {v: np.asarray(ds[v].values) for v in OBS_VARS}
    return OffsetObservations(
        direction=g["direction"].astype(int), stiffness=g["stiffness"].astype(np.float64),
        depth_mm=g["depth_mm"].astype(np.float64), offset_mm=g["offset_mm"].astype(np.float64),
        kind=g["kind"].astype(int), f_n=g["f_n"].astype(np.float64),
        delta_mm=g["delta_mm"].astype(np.float64),
        half_window_mm=float(ds.attrs["half_window_mm"]), cell_mm=float(ds.attrs["cell_mm"]))
