"""The paper's calibration campaign, simulated: every (direction, stiffness, condition,
trial) sweep, processed into prominences, as an xarray Dataset saved to netCDF.

The paper ("Sweeping directions"): 15 stiffnesses x (nodule 2, 4, 6, 8 mm deep, and no
nodule) x 25 trials, in two directions: lateral (5 shifts of 5 mm along x x 5 repeats)
and longitudinal (25 repeats), 3,750 sweeps. Each condition sits on its own region of one
phantom (one uneven surface), 40 mm apart along x, as on the paper's phantom; each region
holds only its own nodule.

The Dataset's schema and its netCDF file (``save_campaign``, ``load_campaign``,
``check_campaign``) are in :mod:`jaxpalp.sim.campaign_io`.
"""

from __future__ import annotations

import dataclasses
import sys
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..grid import DIRECTIONS, PAPER_STIFFNESSES, check_direction
from ..recording import SweepRecording
from .campaign_io import (
    CONDITION_DEPTHS_MM,
    CONDITIONS,
    DATA_VARS,
    build_campaign,
)
from .phantom import Phantom, ecoflex_phantom, random_surface
from .probe import Probe, vlm_probe
from .protocol import default_protocol
from .sweep import RawSweep, simulate_raw, to_recording

#: Lateral trials: shift index = trial // 5, shift = 5 mm x index (0 .. 20 mm).
LATERAL_SHIFT_STEP_MM = 5.0
LATERAL_REPEATS = 5
#: Distance between the conditions' regions along x (mm), as between the paper's nodules.
REGION_SPACING_MM = 40.0
#: Trials sit at sites drawn in +-SITE_RANGE_MM along y (see ``campaign``).
SITE_RANGE_MM = 120.0

#: Optional features a ``features_fn`` may return besides ``DATA_VARS``; kept in the
#: campaign where any is finite.
FEATURE_VARS = ("peak_width_mm",)
#: What the campaign knows of each sweep's nodule (an optional campaign variable each): its
#: true x (mm), where a lab's campaign has the phantom map's.
TRUTH_VARS = ("nodule_x_mm",)
#: ``features_fn(stacked_recording) -> {name: (n,) array}`` for name in DATA_VARS.
FeaturesFn = Callable[[SweepRecording], dict[str, np.ndarray]]


class CampaignResult(NamedTuple):
    """What ``campaign`` returns.

    Attributes:
        dataset: the campaign Dataset (see the module docstring for the schema).
        recordings: the kept raw sweeps, {(direction, stiffness, condition, trial):
            SweepRecording}.
    """

    dataset: Any
    recordings: dict


def signal_features(stacked: SweepRecording) -> dict[str, np.ndarray]:
    """Features of a stack of sweeps through the signal pipeline, ``jaxpalp.signal.process``
    (jitted and vmapped over the stack's leading axis).

    ``valid`` is True where the pipeline returned a finite prominence.

    Args:
        stacked: a ``SweepRecording`` whose leaves carry a leading batch axis.

    Returns:
        {name: (n,) array} for name in ``DATA_VARS``, and the peak's width
        (``peak_width_mm``, :func:`jaxpalp.signal.width.peak_width`).
    """
    from ..signal import process

    f = process(stacked)
    prom = np.asarray(f.prominence, float)
    return {
        "prominence": prom,
        "t_peak_s": np.asarray(f.t_peak, float),
        "x_n_mm": np.asarray(f.x_n, float),
        "y_n_mm": np.asarray(f.y_n, float),
        "valid": np.isfinite(prom).astype(float),
        "peak_width_mm": np.asarray(f.peak_width_mm, float),
    }


def unstack(stacked: SweepRecording, i: int) -> SweepRecording:
    """Sweep ``i`` of a stacked ``SweepRecording``."""
    return jax.tree.map(lambda a: np.asarray(a)[i], stacked)


def stack_raw(raw: RawSweep, template: SweepRecording, stiffness, starts) -> SweepRecording:
    """A stacked ``SweepRecording`` of a batch of raw sweeps sharing one protocol.

    ``template`` is the validated recording of one sweep of the batch (same protocol, so
    the same timestamps and static metadata); every leaf gains the batch axis.
    """
    n = raw.force_n.shape[0]

    def bcast(a):
        return None if a is None else np.broadcast_to(np.asarray(a), (n,) + np.shape(a))

    return dataclasses.replace(
        template,
        force_time=bcast(template.force_time),
        force=np.asarray(raw.force_n, np.float64),
        indentation=np.asarray(raw.indentation_mm, np.float64),
        position_time=bcast(template.position_time),
        x=np.asarray(raw.x_mm, np.float64),
        y=np.asarray(raw.y_mm, np.float64),
        tactile_time=bcast(template.tactile_time),
        tactile=np.asarray(raw.tactile, np.float64),
        taxel_positions=bcast(template.taxel_positions),
        stiffness=np.asarray(stiffness, np.float64),
        commanded_start_mm=np.asarray(starts, np.float64),
        commanded_length_mm=bcast(template.commanded_length_mm),
        commanded_speed_mm_per_s=bcast(template.commanded_speed_mm_per_s),
        commanded_indentation_mm=bcast(template.commanded_indentation_mm),
    )


def _check_arguments(stiffnesses, conditions, n_trials, directions, batch_size):
    """The stiffness levels (Nm/rad) of a campaign, its other arguments checked."""
    k = np.asarray(stiffnesses, np.float64)
    if k.ndim != 1 or k.size == 0 or not np.all(np.isfinite(k)):
        raise ValueError(f"campaign.stiffnesses: expected a non-empty 1-D sequence, got {k}")
    bad = [c for c in conditions if c not in CONDITIONS]
    if bad or len(conditions) == 0 or len(set(conditions)) != len(conditions):
        raise ValueError(
            f"campaign.conditions: expected distinct names from {CONDITIONS}, got "
            f"{list(conditions)}"
        )
    if not (isinstance(n_trials, int | np.integer) and n_trials >= 1):
        raise ValueError(f"campaign.n_trials: expected an int >= 1, got {n_trials!r}")
    for d in directions:
        check_direction(d, "campaign.directions")
    if not (isinstance(batch_size, int) and batch_size >= 1):
        raise ValueError(f"campaign.batch_size: expected an int >= 1, got {batch_size!r}")
    return k


def _phantom_axes() -> Phantom:
    """vmap axes of a per-sweep phantom: nodule arrays batched, the rest shared."""
    return Phantom(**{f: (0 if f.startswith("nodule_") else None) for f in Phantom._fields})


def _probe_axes() -> Probe:
    return Probe(**{f: (0 if f == "stiffness" else None) for f in Probe._fields})


_fold_keys = jax.jit(jax.vmap(jax.random.fold_in, in_axes=(None, 0)))
_batched = jax.jit(
    jax.vmap(simulate_raw, in_axes=(0, _phantom_axes(), _probe_axes(), None, 0)),
    static_argnums=(3,),
)


class _Cells(NamedTuple):
    """What ``_simulate_batch`` needs of one direction's campaign (flattened cells)."""

    key: Any
    ki: np.ndarray
    ci: np.ndarray
    ti: np.ndarray
    depth: np.ndarray
    present: np.ndarray
    x_c: np.ndarray
    y_c: np.ndarray
    start: np.ndarray
    phantom: Phantom
    probe: Probe
    k_levels: np.ndarray
    protocol: Any
    n_c: int
    n_t: int
    batch_size: int


def _padded(idx: np.ndarray, batch_size: int) -> np.ndarray:
    """``idx`` with its last cell repeated up to ``batch_size`` (one compiled shape)."""
    return np.concatenate([idx, np.full(batch_size - idx.size, idx[-1])])


def _simulate_batch(idx: np.ndarray, c: _Cells) -> RawSweep:
    """Raw sweeps of the cells ``idx`` (padded to the batch size: one compiled shape)."""
    idx_p = _padded(idx, c.batch_size)
    flat = (c.ki[idx_p] * c.n_c + c.ci[idx_p]) * c.n_t + c.ti[idx_p]
    keys = _fold_keys(c.key, jnp.asarray(flat))
    ph = c.phantom._replace(
        nodule_depth_mm=jnp.asarray(c.depth[idx_p, None], jnp.float32),
        nodule_x_mm=jnp.asarray(c.x_c[idx_p, None], jnp.float32),
        nodule_y_mm=jnp.asarray(c.y_c[idx_p, None], jnp.float32),
        nodule_radius_mm=jnp.broadcast_to(c.phantom.nodule_radius_mm, (idx_p.size, 1)),
        nodule_present=jnp.asarray(c.present[idx_p, None]),
    )
    pr = c.probe._replace(stiffness=jnp.asarray(c.k_levels[c.ki[idx_p]], jnp.float32))
    raw = _batched(keys, ph, pr, c.protocol, jnp.asarray(c.start[idx_p], jnp.float32))
    return jax.tree.map(np.asarray, raw)


def campaign(
    key,
    *,
    stiffnesses: Sequence[float] = PAPER_STIFFNESSES,
    conditions: Sequence[str] = CONDITIONS,
    n_trials: int = 25,
    directions: Sequence[str] = DIRECTIONS,
    phantom_overrides: dict | None = None,
    probe_overrides: dict | None = None,
    protocol_overrides: dict | None = None,
    surface_overrides: dict | None = None,
    features_fn: FeaturesFn | None = None,
    keep_raw: int = 0,
    batch_size: int = 125,
    progress: bool | None = None,
    tissue: str = "sim-ecoflex-00-10",
    site_range_mm: float = SITE_RANGE_MM,
    share: tuple[int, int] | None = None,
) -> CampaignResult:
    """Run the paper's calibration protocol in simulation (deterministic for a key).

    Args:
        key: PRNG key (the phantom's surface and every sweep derive from it).
        stiffnesses: stiffness levels (Nm/rad); the paper's 15 by default.
        conditions: names from ``CONDITIONS``.
        n_trials: trials per cell (25). Lateral trial t uses shift 5 mm x (t // 5).
        directions: which directions to run.
        phantom_overrides: keyword arguments for ``ecoflex_phantom`` (e.g.
            ``shear_modulus_kpa``, ``thickness_mm``, ``nodule_diameter_mm``).
        probe_overrides: keyword arguments for ``vlm_probe`` (besides the stiffness).
        protocol_overrides: keyword arguments for both protocols (e.g. ``speed_mm_s``),
            or {"lateral": {...}, "longitudinal": {...}}.
        surface_overrides: keyword arguments for ``random_surface`` (e.g. ``rms_mm``).
        features_fn: maps a stacked ``SweepRecording`` (leading batch axis) to the
            DATA_VARS arrays; default ``signal_features`` (the signal pipeline).
        keep_raw: keep this many first trials of every cell as ``SweepRecording``s.
        batch_size: sweeps per vmapped simulator call (at most a direction's cells: a
            smaller campaign is not padded to it).
        progress: show a tqdm bar; default when stderr is a terminal.
        tissue: the tissue id stored in the Dataset and the recordings.
        site_range_mm: each (condition, trial) sits at its own site along y, drawn
            uniformly in +-site_range_mm from the key (both directions share it), so the
            trials sample the surface's unevenness over the nodule instead of repeating one
            patch; 0 puts every trial of a condition at y = 0 (one nodule, as on the
            paper's phantom).
        share: ``(index, count)``: simulate only share ``index`` of ``count`` of every
            direction's cells (:func:`share_cells`: whole batches of the one-process
            campaign, so every batch, and its features, is the same); the others stay
            NaN / invalid. Every sweep's key is folded in from its cell, so the shares of
            one key merge into the whole campaign (``fitting.distributed.campaign`` runs
            one share per process).

    Returns:
        A ``CampaignResult`` (Dataset, kept recordings).
    """
    conds = tuple(conditions)
    k_levels = _check_arguments(stiffnesses, conds, n_trials, directions, batch_size)
    batch_size = min(int(batch_size), len(k_levels) * len(conds) * n_trials)
    if share is not None and not (len(share) == 2 and 0 <= int(share[0]) < int(share[1])):
        raise ValueError(f"campaign.share: expected (index, count) with 0 <= index < count, "
                         f"got {share!r}")
    features_fn = signal_features if features_fn is None else features_fn
    seed = int(np.asarray(jax.random.key_data(key)).ravel()[-1]) if key is not None else 0
    k_surf, k_sweeps = jax.random.split(key)
    surface = random_surface(k_surf, **(surface_overrides or {}))
    site_y = _site_y(jax.random.fold_in(k_surf, 1), conds, n_trials, site_range_mm)
    shift = np.zeros((len(DIRECTIONS), n_trials))
    shift[0] = LATERAL_SHIFT_STEP_MM * (np.arange(n_trials) // LATERAL_REPEATS)
    out = _Outputs.empty((len(DIRECTIONS), len(k_levels), len(conds), n_trials))
    n_cells = out.data["valid"][0].size
    n_share = n_cells if share is None else share_cells(n_cells, batch_size, *share).size
    bar = _progress_bar(sys.stderr.isatty() if progress is None else progress,
                        len(directions) * n_share)
    for direction in directions:
        protocol = default_protocol(direction, **_overrides_for(protocol_overrides, direction))
        cells = _direction_cells(
            jax.random.fold_in(k_sweeps, DIRECTIONS.index(direction)), protocol, k_levels,
            conds, site_y, shift[0], surface, phantom_overrides or {}, probe_overrides or {},
            batch_size,
        )
        _run_direction(cells, conds, features_fn, keep_raw, tissue, out, bar, share)
        out.data["nodule_x_mm"][DIRECTIONS.index(direction), cells.ki, cells.ci, cells.ti] = (
            np.where(cells.present > 0, cells.x_c, np.nan))
    if bar is not None:
        bar.close()
    attrs = {"tissue": tissue, "synthetic": 1, "seed": seed, "n_raw_kept": len(out.kept)}
    ds = _dataset(out.data, shift, site_y, k_levels, conds, attrs, float(site_range_mm))
    if any(d not in directions for d in DIRECTIONS):
        ds = ds.sel(direction=[d for d in DIRECTIONS if d in directions])
    return CampaignResult(ds, out.kept)


# ---------------------------------------------------------------------------------------
# The phases of campaign
# ---------------------------------------------------------------------------------------


def _site_y(key, conds: tuple[str, ...], n_t: int, site_range_mm: float) -> np.ndarray:
    """(n_conditions, n_trials) site of every (condition, trial) along y (mm), indexed by
    the condition's name so that a reduced campaign puts a condition's trials where the
    full one does."""
    site_all = np.asarray(jax.random.uniform(
        key, (len(CONDITIONS), n_t), minval=-1.0, maxval=1.0)) * float(site_range_mm)
    return site_all[[CONDITIONS.index(c) for c in conds]]


def _overrides_for(protocol_overrides: dict | None, direction: str) -> dict:
    """The protocol overrides of one direction (shared, or given per direction)."""
    over = protocol_overrides or {}
    return over.get(direction, over) if any(k in over for k in DIRECTIONS) else over


def _progress_bar(progress: bool, total: int):
    if not progress:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, desc="campaign", unit="sweep")


def _direction_cells(key, protocol, k_levels, conds, site_y, lateral_shift_mm, surface,
                     phantom_overrides: dict, probe_overrides: dict, batch_size: int) -> _Cells:
    """Every (stiffness, condition, trial) cell of one direction, flattened in that order:
    its nodule, its commanded start (mm), and the shared phantom, probe and protocol.

    Each condition has its region along x (``REGION_SPACING_MM`` apart); a trial sweeps
    through its site (``site_y``): lateral sweeps start half a length before it along y,
    shifted along x by the trial's shift; longitudinal ones half a length before it along
    their sweep direction.
    """
    n_k, n_c, n_t = len(k_levels), len(conds), site_y.shape[1]
    ki, ci, ti = (a.ravel() for a in np.meshgrid(
        np.arange(n_k), np.arange(n_c), np.arange(n_t), indexing="ij"))
    region_x = REGION_SPACING_MM * (np.asarray(
        [CONDITIONS.index(c) for c in conds], float) - 2.0)
    x_c = region_x[ci]
    y_c = site_y[ci, ti]
    if protocol.direction == "lateral":
        start = np.stack([x_c + lateral_shift_mm[ti], y_c - protocol.length_mm / 2], 1)
    else:
        s = protocol.sweep_sign
        start = np.stack([x_c - s * protocol.length_mm / 2, y_c], 1)
    depth = np.asarray([CONDITION_DEPTHS_MM[CONDITIONS.index(c)] for c in conds])[ci]
    present = np.isfinite(depth).astype(np.float32)
    depth = np.where(np.isfinite(depth), depth, 5.0)
    template = ecoflex_phantom(surface=surface, nodule_depth_mm=[5.0], nodule_x_mm=[0.0],
                               nodule_y_mm=[0.0], **phantom_overrides)
    probe0 = vlm_probe(float(k_levels[0]), **probe_overrides)
    for k in k_levels:  # validate every level up front
        vlm_probe(float(k), **probe_overrides)
    return _Cells(key, ki, ci, ti, depth, present, x_c, y_c, start, template, probe0,
                  k_levels, protocol, n_c, n_t, batch_size)


class _Outputs(NamedTuple):
    """What the batches fill: the DATA_VARS arrays (direction, stiffness, condition,
    trial) and the kept recordings."""

    data: dict
    kept: dict

    @classmethod
    def empty(cls, shape) -> _Outputs:
        data = {v: np.full(shape, np.nan) for v in (*DATA_VARS, *FEATURE_VARS, *TRUTH_VARS)}
        data["valid"] = np.zeros(shape, bool)
        return cls(data, {})


def share_indices(n: int, index: int, count: int) -> np.ndarray:
    """Share ``index`` of ``count`` of ``n`` items: a contiguous block of ``range(n)``
    (``np.array_split``: the first ``n % count`` shares hold one item more). The shares of
    every index partition ``range(n)`` in order."""
    if not (isinstance(count, int | np.integer) and count >= 1 and 0 <= index < count):
        raise ValueError(f"share: expected 0 <= index < count, got index {index!r}, "
                         f"count {count!r}")
    return np.array_split(np.arange(int(n)), int(count))[int(index)]


def share_cells(n: int, batch_size: int, index: int, count: int) -> np.ndarray:
    """The cells of share ``index`` of ``count`` of a direction's ``n`` flattened cells:
    share ``index`` of the one-process campaign's batches of ``batch_size``
    (:func:`share_indices` over the batches), so that a share's batches, and the
    features computed on each, are those of one process."""
    n_batches = -(-int(n) // int(batch_size))
    mine = share_indices(n_batches, index, count)
    if mine.size == 0:
        return np.arange(0)
    return np.arange(mine[0] * batch_size, min((mine[-1] + 1) * batch_size, int(n)))


def _run_direction(c: _Cells, conds, features_fn: FeaturesFn, keep_raw: int, tissue: str,
                   out: _Outputs, bar, share: tuple[int, int] | None = None) -> None:
    """Simulate and process every cell of one direction, batch by batch, into ``out``.

    Simulate ahead: a worker thread runs the simulator on batch j + 1 while this thread
    extracts the features of batch j (XLA releases the GIL, so the two use both cores of a
    small machine). The result does not depend on the overlap.
    """
    cells = (np.arange(c.ki.size) if share is None
             else share_cells(c.ki.size, c.batch_size, *share))
    n = cells.size
    if n == 0:
        return
    batches = [cells[lo:lo + c.batch_size] for lo in range(0, n, c.batch_size)]
    with ThreadPoolExecutor(max_workers=1) as pool:
        ahead = pool.submit(_simulate_batch, batches[0], c)
        for j, idx in enumerate(batches):
            raw = ahead.result()
            if j + 1 < len(batches):
                ahead = pool.submit(_simulate_batch, batches[j + 1], c)
            _keep_recordings(raw, idx, c, conds, keep_raw, tissue, out.kept)
            _store_features(raw, idx, c, features_fn, tissue, out.data)
            if bar is not None:
                bar.update(idx.size)


def _recording(raw: RawSweep, jj: int, i: int, c: _Cells, tissue: str, **extra):
    """Sweep ``jj`` of a simulated batch, cell ``i``, as a validated ``SweepRecording``."""
    return to_recording(
        RawSweep(*(a[jj] for a in raw)), c.probe.with_stiffness(float(c.k_levels[c.ki[i]])),
        c.protocol, c.start[i], tissue_id=tissue, **extra,
    )


def _keep_recordings(raw: RawSweep, idx, c: _Cells, conds, keep_raw: int, tissue: str,
                     kept: dict) -> None:
    """Keep the batch's sweeps of the first ``keep_raw`` trials of every cell."""
    direction = c.protocol.direction
    for jj, i in enumerate(idx):
        if c.ti[i] < keep_raw:
            key = (direction, float(c.k_levels[c.ki[i]]), conds[c.ci[i]], int(c.ti[i]))
            kept[key] = _recording(raw, jj, i, c, tissue, condition=conds[c.ci[i]],
                                   trial=int(c.ti[i]))


def _store_features(raw: RawSweep, idx, c: _Cells, features_fn: FeaturesFn, tissue: str,
                    data: dict) -> None:
    """The batch's features (``features_fn`` on the stacked recordings) into ``data``.

    ``features_fn`` sees the whole padded batch (its last cell repeated, as simulated):
    one batch shape, so a short last batch does not compile the signal pipeline again.
    """
    m = idx.size
    idx_p = _padded(idx, c.batch_size)
    stacked = stack_raw(raw, _recording(raw, 0, idx[0], c, tissue),
                        c.k_levels[c.ki[idx_p]], c.start[idx_p])
    feats = features_fn(stacked)
    di = DIRECTIONS.index(c.protocol.direction)
    for v in (*DATA_VARS, *(v for v in FEATURE_VARS if v in feats)):
        vals = np.asarray(feats[v])[:m]
        if v == "valid":
            vals = vals.astype(bool)
        data[v][di, c.ki[idx], c.ci[idx], c.ti[idx]] = vals


def site_repeat(n_trials: int, site_range_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """(direction, trial) site and repeat indices of the simulated campaign's trials.

    With ``site_range_mm > 0`` every trial sits at its own site along y (site = trial,
    repeat 0); with 0, lateral trials repeat each of the 5 shifts 5 times (site = trial // 5)
    and longitudinal ones repeat one site (repeat = trial), as on the paper's phantom.
    """
    t = np.arange(n_trials)
    if site_range_mm > 0:
        return np.stack([t, t]), np.zeros((len(DIRECTIONS), n_trials), np.int64)
    site = np.stack([t // LATERAL_REPEATS, np.zeros_like(t)])
    repeat = np.stack([t % LATERAL_REPEATS, t])
    return site, repeat


def _dataset(data: dict, shift, site_y, k_levels, conds, attrs: dict, site_range_mm: float):
    """The campaign Dataset (both directions; ``campaign_io.build_campaign``)."""
    site, repeat = site_repeat(shift.shape[1], site_range_mm)
    extra = {v: data[v] for v in (*FEATURE_VARS, *TRUTH_VARS) if np.isfinite(data[v]).any()}
    return build_campaign({v: data[v] for v in DATA_VARS}, stiffnesses=k_levels,
                          conditions=conds, shift_mm=shift, site_y_mm=site_y, attrs=attrs,
                          site=site, repeat=repeat, extra=extra)
