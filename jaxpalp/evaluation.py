"""Batched closed-loop evaluation of Algorithm 1 (the paper's protocol, in simulation).

Episodes run through :func:`jaxpalp.controller.run_episode`, vmapped over episodes and
sharded over every local device with ``jax.sharding`` (one mesh axis, "episodes"), in
chunks so that a progress bar can follow them. The same command therefore scales from
this laptop-class CPU to a multi-GPU host.

Two fidelities share the metrics:

- **prominence level** (:func:`prominence_level`): the sensing samples prominences from
  "truth" sensor tables (a fitted model), the controller decides with its own tables
  (the same fitted model, or the KDE route): fast, tens of thousands of episodes.
- **trace level**: raw simulated sweeps through the signal pipeline; the episodes are
  produced elsewhere (``fitting.evaluation``) and summarised with :func:`summarise`.

Metrics per case (true depth, or no nodule) and overall: detection rate, false-positive
rate, P(N) after the first lateral sweep (lowest with a nodule, highest without), depth
RMSE and worst absolute error (over the detected episodes), sweeps (median, min, max),
final max P(d), and (x, y) localisation RMSE where the sensing reports coordinates.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec
from jaxtyping import Array, Float, Int

from .controller import Controller, ControllerState, Sense, run_episode, table_sense
from .sensor import MixtureTable


class Outcome(NamedTuple):
    """Per-episode outcome of a batch (numpy arrays, leading axis = episode).

    Attributes:
        cell: the hidden truth: depth index, or n_depth for no nodule.
        p_nodule: final P(N).
        p_nodule_first: P(N) after the first (lateral) sweep.
        depth_mm: final depth estimate (Eq. 5).
        max_p_depth: final max P(d).
        x_mm, y_mm: final position estimate (NaN if never localised).
        sweeps: sweeps taken.
        n_rejected: rejected observations.
    """

    cell: np.ndarray
    p_nodule: np.ndarray
    p_nodule_first: np.ndarray
    depth_mm: np.ndarray
    max_p_depth: np.ndarray
    x_mm: np.ndarray
    y_mm: np.ndarray
    sweeps: np.ndarray
    n_rejected: np.ndarray


def outcome(ctrl: Controller, states: ControllerState, cells) -> Outcome:
    """Summarise a batch of final controller states."""
    res = jax.vmap(ctrl.result)(states)
    first = jax.nn.sigmoid(states.history.logit_nodule[:, 0])
    return Outcome(
        cell=np.asarray(cells),
        p_nodule=np.asarray(res.p_nodule),
        p_nodule_first=np.asarray(first),
        depth_mm=np.asarray(res.depth_estimate),
        max_p_depth=np.asarray(jnp.max(res.p_depth, axis=-1)),
        x_mm=np.asarray(res.x),
        y_mm=np.asarray(res.y),
        sweeps=np.asarray(res.sweeps),
        n_rejected=np.asarray(states.n_rejected),
    )


def episode_mesh(devices=None) -> Mesh:
    """A one-axis mesh ("episodes") over the given (default: all local) devices."""
    devices = jax.local_devices() if devices is None else devices
    return Mesh(np.asarray(devices), ("episodes",))


def run_batched(
    ctrl: Controller,
    make_sense: Callable[[Int[Array, ""]], Sense],
    cells,
    key,
    *,
    chunk: int = 8192,
    progress: bool = False,
    mesh: Mesh | None = None,
    desc: str = "episodes",
    episode_fn: Callable | None = None,
    episode: tuple[Callable, object] | None = None,
) -> tuple[Outcome, ControllerState]:
    """Run one episode per entry of ``cells``, sharded over ``mesh``, in chunks.

    Args:
        ctrl: the controller.
        make_sense: builds the episode's pure sensing function from its hidden cell.
        cells: (n_episodes,) hidden truths (depth index, or n_depth for no nodule).
        key: PRNG key; episode i uses fold_in(key, i), so results do not depend on the
            chunk size or the number of devices.
        chunk: episodes per compiled call (rounded up to a multiple of the devices).
        progress: show a tqdm progress bar.
        mesh: device mesh (default: every local device).
        desc: progress-bar label.
        episode_fn: ``(key, cell) -> final ControllerState`` replacing the default
            ``run_episode(ctrl, make_sense(cell), key)`` (``make_sense`` is then unused).
        episode: ``(builder, params)``, the form that compiles once: a module-level
            ``builder(ctrl, params, key, cell) -> final ControllerState`` and its PyTree
            ``params`` (tables, campaign arrays) are arguments of one cached, jitted
            program, so later calls with the same shapes reuse it. ``make_sense`` and
            ``episode_fn`` build a new program per call.

    Returns:
        (outcome of every episode, the final states of the last chunk).
    """
    mesh = episode_mesh() if mesh is None else mesh
    n_dev = mesh.devices.size
    cells = np.asarray(cells, np.int32)
    n = cells.shape[0]
    chunk = max(n_dev, -(-min(chunk, n) // n_dev) * n_dev)
    sharding = NamedSharding(mesh, PartitionSpec("episodes"))

    if episode is not None:
        builder, params = episode
        compiled = _compiled_episodes(builder, sharding)

        def batched(keys, c):
            return compiled(ctrl, params, keys, c)
    else:
        def one(k, cell):
            if episode_fn is not None:
                return episode_fn(k, cell)
            return run_episode(ctrl, make_sense(cell), k)

        batched = jax.jit(jax.vmap(one), in_shardings=(sharding, sharding),
                          out_shardings=sharding)
    index = np.arange(n)
    parts = []
    states = None
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=n, desc=desc, unit="ep")
    for start in range(0, n, chunk):
        idx = index[start : start + chunk]
        pad = chunk - idx.size
        idx_p = np.concatenate([idx, np.zeros(pad, idx.dtype)])
        keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(jnp.asarray(idx_p))
        c = jnp.asarray(cells[idx_p])
        keys = jax.device_put(keys, sharding)
        c = jax.device_put(c, sharding)
        states = batched(keys, c)
        out = outcome(ctrl, states, cells[idx_p])
        parts.append(Outcome(*(a[: idx.size] for a in out)))
        if bar is not None:
            bar.update(idx.size)
    if bar is not None:
        bar.close()
    merged = Outcome(*(np.concatenate(a) for a in zip(*parts, strict=True)))
    return merged, states


_COMPILED: dict = {}


def _compiled_episodes(builder: Callable, sharding: NamedSharding):
    """One jitted, vmapped, sharded program per (builder, sharding), cached."""
    key = (builder, sharding)
    if key not in _COMPILED:
        batched = jax.vmap(builder, in_axes=(None, None, 0, 0))
        _COMPILED[key] = jax.jit(batched, in_shardings=(None, None, sharding, sharding),
                                 out_shardings=sharding)
    return _COMPILED[key]


def table_episode(ctrl: Controller, tables, key, cell) -> ControllerState:
    """An episode whose sweeps sample the ``(lateral, longitudinal)`` truth tables."""
    return run_episode(ctrl, table_sense(tables[0], tables[1], cell), key)


def campaign_episode(ctrl: Controller, params, key, cell) -> ControllerState:
    """An episode resampling a campaign: ``params = (prominence, cell -> condition)``."""
    prominence, condition_of_cell = params
    return run_episode(ctrl, campaign_sense(prominence, condition_of_cell[cell]), key)


def prominence_level(
    ctrl: Controller,
    truth_lateral: MixtureTable,
    truth_longitudinal: MixtureTable,
    cells,
    key,
    **kwargs,
) -> Outcome:
    """Episodes whose sweeps sample prominences from the "truth" tables.

    Coordinates are not simulated at this level (x, y of the outcome are NaN).
    """

    out, _ = run_batched(ctrl, None, cells, key,
                         episode=(table_episode, (truth_lateral, truth_longitudinal)), **kwargs)
    return out


def campaign_sense(
    prominence: Float[Array, "2 n_stiffness n_condition n_trial"],
    condition: Int[Array, ""],
    x: float = jnp.nan,
    y: float = jnp.nan,
) -> Sense:
    """Sensing by resampling measured (or simulated) prominences of a campaign.

    Each sweep draws one trial of ``prominence[direction, stiffness, condition, :]``
    uniformly: the empirical distribution of a held-out campaign, with no model in
    between. A NaN entry (an invalid trial) is drawn like any other and the controller
    rejects it, as it would on the rig.

    Args:
        prominence: campaign prominences (N), (direction, stiffness, condition, trial);
            the stiffness axis must be the controller grid's levels.
        condition: the hidden truth, an index along the condition axis.
        x, y: the nodule's position (mm) reported with every sweep over a nodule
            (NaN: not simulated at this level).
    """
    prominence = jnp.asarray(prominence)
    n_trial = prominence.shape[-1]

    def sense(key, action):
        t = jax.random.randint(key, (), 0, n_trial)
        f = prominence[action.direction, action.stiffness_index, condition, t]
        return f, jnp.asarray(x, f.dtype), jnp.asarray(y, f.dtype)

    return sense


def protocol_cells(grid, depths_mm=(2.0, 4.0, 6.0, 8.0), n_per_case: int = 1000) -> np.ndarray:
    """The paper's cases: ``n_per_case`` episodes per depth and as many without a nodule."""
    idx = [grid.depth_index(d) for d in depths_mm] + [grid.n_depth]
    return np.repeat(np.asarray(idx, np.int32), int(n_per_case))


def summarise(
    out: Outcome,
    depths_mm: np.ndarray,
    threshold: float,
    true_xy_mm: tuple[np.ndarray, np.ndarray] | None = None,
) -> dict:
    """Metrics per case and overall.

    Args:
        out: episode outcomes.
        depths_mm: the grid's depths (mm); cell n_depth means no nodule.
        threshold: P_N^th (detection is P(N) >= threshold).
        true_xy_mm: per-episode true (x, y) in mm, for the localisation RMSE.

    Returns:
        {"cases": [ {case metrics} ...], "overall": {...}}.
    """
    n_depth = len(depths_mm)
    has = out.cell < n_depth
    detected = out.p_nodule >= threshold
    true_depth = np.where(has, np.asarray(depths_mm)[np.minimum(out.cell, n_depth - 1)], np.nan)
    err = out.depth_mm - true_depth

    def block(mask, label, nodule):
        m = {"case": label, "episodes": int(mask.sum())}
        if mask.sum() == 0:
            return m
        sw = out.sweeps[mask]
        m.update(
            sweeps_median=float(np.median(sw)), sweeps_min=int(sw.min()), sweeps_max=int(sw.max()),
        )
        if nodule:
            # depth errors of the detected episodes (a missed nodule has no depth estimate)
            e = err[mask & detected] if (mask & detected).any() else np.full(1, np.nan)
            m.update(
                detection_rate=float(detected[mask].mean()),
                p_nodule_first_min=float(out.p_nodule_first[mask].min()),
                depth_rmse_mm=float(np.sqrt(np.mean(e**2))),
                depth_max_abs_error_mm=float(np.max(np.abs(e))),
                final_max_p_depth_median=float(np.median(out.max_p_depth[mask])),
            )
            if true_xy_mm is not None:
                tx, ty = (np.asarray(a)[mask] for a in true_xy_mm)
                dx, dy = out.x_mm[mask] - tx, out.y_mm[mask] - ty
                ok = np.isfinite(dx) & np.isfinite(dy)
                m["xy_rmse_mm"] = float(np.sqrt(np.mean(dx[ok] ** 2 + dy[ok] ** 2))) if ok.any() \
                    else float("nan")
                m["localised_rate"] = float(ok.mean())
        else:
            m.update(
                false_positive_rate=float(detected[mask].mean()),
                p_nodule_first_max=float(out.p_nodule_first[mask].max()),
            )
        return m

    cases = []
    for c in np.unique(out.cell):
        mask = out.cell == c
        if c < n_depth:
            cases.append(block(mask, f"{depths_mm[c]:g} mm", True))
        else:
            cases.append(block(mask, "no nodule", False))
    overall = block(has, "all nodules", True)
    overall.update({k: v for k, v in block(~has, "none", False).items()
                    if k in ("false_positive_rate", "p_nodule_first_max")})
    overall["sweeps_median_all"] = float(np.median(out.sweeps))
    return {"cases": cases, "overall": overall}


class TraceGeometry(NamedTuple):
    """Where one trace-level episode's nodule and lateral line are (mm)."""

    nodule_xy: Float[Array, "2"]
    lateral_start: Float[Array, "2"]


def trace_geometry(key, length_mm: float, area_mm: float = 100.0, shift_mm=(0.0, 20.0),
                   y_offset_mm: float = 20.0) -> TraceGeometry:
    """A random episode layout: the nodule anywhere in a ``area_mm`` square around the
    origin, the lateral line 0–20 mm to its +x side (the calibrated shifts) and starting
    ``length/2 +- y_offset`` before it along y (the random starting offset)."""
    u = jax.random.uniform(key, (4,))
    xy = (u[:2] - 0.5) * area_mm
    shift = shift_mm[0] + (shift_mm[1] - shift_mm[0]) * u[2]
    y0 = xy[1] - 0.5 * length_mm + (2.0 * u[3] - 1.0) * y_offset_mm
    return TraceGeometry(xy, jnp.stack([xy[0] + shift, y0]))


def trace_level(
    ctrl: Controller,
    phantom,
    probe,
    cells,
    key,
    *,
    lateral_protocol=None,
    longitudinal_protocol=None,
    signal_params=None,
    **kwargs,
) -> tuple[Outcome, np.ndarray, ControllerState]:
    """Episodes on raw simulated sweeps (``jaxpalp.trace_sense``), batched and sharded.

    Each episode places one nodule (its cell's depth; none for the no-nodule cell) at a
    random position of ``phantom`` (whose surface is shared) with a random lateral line
    (:func:`trace_geometry`).

    Args:
        ctrl: the controller.
        phantom: a ``jaxpalp.sim.Phantom`` with one nodule slot (its depth / position /
            presence are replaced per episode).
        probe: a ``jaxpalp.sim.Probe`` (its stiffness follows the actions).
        cells: (n_episodes,) hidden truths.
        key: PRNG key.
        lateral_protocol, longitudinal_protocol: sweep protocols (paper defaults).
        signal_params: ``jaxpalp.signal.SignalParams``.
        **kwargs: for :func:`run_batched` (chunk, progress, mesh, desc).

    Returns:
        (outcomes, true nodule (x, y) per episode in mm, shape (n_episodes, 2), the final
        states of the last chunk: all episodes when ``chunk`` >= their number).
    """
    from . import sim
    from .trace_sense import trace_sense

    lat_p = sim.lateral_protocol() if lateral_protocol is None else lateral_protocol
    lon_p = sim.longitudinal_protocol() if longitudinal_protocol is None else longitudinal_protocol
    n_depth = ctrl.grid.n_depth
    depth_of_cell = jnp.asarray(list(ctrl.grid.depths) + [float(np.mean(ctrl.grid.depths))],
                                jnp.float32)

    def episode(k, cell):
        k_geo, k_run = jax.random.split(k)
        geo = trace_geometry(k_geo, lat_p.length_mm)
        ph = phantom._replace(
            nodule_depth_mm=depth_of_cell[cell][None],
            nodule_x_mm=geo.nodule_xy[0][None],
            nodule_y_mm=geo.nodule_xy[1][None],
            nodule_present=(cell < n_depth).astype(jnp.float32)[None],
        )
        sense = trace_sense(ctrl.grid, ph, probe, lat_p, lon_p, geo.lateral_start,
                            signal_params)
        return run_episode(ctrl, sense, k_run, sense_sees_state=True)

    out, states = run_batched(ctrl, None, cells, key, episode_fn=episode, **kwargs)
    n = len(np.asarray(cells))
    keys = jax.vmap(lambda i: jax.random.split(jax.random.fold_in(key, i))[0])(jnp.arange(n))
    xy = np.asarray(jax.vmap(lambda k: trace_geometry(k, lat_p.length_mm).nodule_xy)(keys))
    return out, xy, states
