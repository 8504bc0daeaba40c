"""Batched closed-loop evaluation of Algorithm 1 (the paper's protocol, in simulation).

Episodes run through :func:`jaxpalp.controller.run_episode`, vmapped over episodes and
sharded over every local device with ``jax.sharding`` (one mesh axis, "episodes"), in
chunks so that a progress bar can follow them: the same call scales from a laptop-class
CPU to a multi-GPU host.

Two fidelities share the metrics:

- **prominence level** (:func:`prominence_level`): the sensing samples prominences from
  "truth" sensor tables (a fitted model), the controller decides with its own tables
  (the same fitted model, or the KDE route): fast, tens of thousands of episodes.
- **trace level** (:func:`trace_level`): raw simulated sweeps through the signal
  pipeline inside the episode loop: honest, slower (hundreds of episodes); the nodule at
  the cells' grid depths or at continuous depths drawn per episode (``depth_range_mm``),
  on one shared surface or on a fresh surface per episode (``fresh_surfaces``).

Every batch goes through :func:`run_batched` with one episode form, ``(builder, params)``
(:func:`table_episode`, :func:`campaign_episode`, :func:`trace_episode`).

The metrics of the outcomes (accuracy, effort, coverage of the credible intervals, P(N)
reliability) are :mod:`jaxpalp.studies.metrics`, re-exported here (``summarise`` ...).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec
from jaxtyping import Array, Float, Int

from ..controller import Controller, ControllerState, Sense, run_episode, table_sense
from ..sensor import MixtureTable
from .metrics import Outcome

#: ``builder(ctrl, params, key, cell) -> final ControllerState``: one episode, for
#: :func:`run_batched`.
EpisodeBuilder = Callable[[Controller, object, Array, Int[Array, ""]], ControllerState]


def outcome(ctrl: Controller, states: ControllerState, cells) -> Outcome:
    """Summarise a batch of final controller states."""
    res = jax.vmap(ctrl.result)(states)
    first = jax.nn.sigmoid(states.history.logit_nodule[:, 0])
    cells = np.asarray(cells)
    depths = np.asarray(ctrl.grid.depths, np.float64)
    return Outcome(
        cell=cells,
        p_nodule=np.asarray(res.p_nodule),
        p_nodule_first=np.asarray(first),
        depth_mm=np.asarray(res.depth_estimate),
        max_p_depth=np.asarray(jnp.max(res.p_depth, axis=-1)),
        x_mm=np.asarray(res.x),
        y_mm=np.asarray(res.y),
        sweeps=np.asarray(res.sweeps),
        n_rejected=np.asarray(states.n_rejected),
        p_depth=np.asarray(res.p_depth),
        true_depth_mm=np.where(cells < len(depths),
                               depths[np.minimum(cells, len(depths) - 1)], np.nan),
    )


def episode_mesh(devices=None) -> Mesh:
    """A one-axis mesh ("episodes") over the given (default: all local) devices."""
    devices = jax.local_devices() if devices is None else devices
    return Mesh(np.asarray(devices), ("episodes",))


def run_batched(
    ctrl: Controller,
    cells,
    key,
    *,
    episode: tuple[EpisodeBuilder, object],
    chunk: int = 8192,
    progress: bool = False,
    mesh: Mesh | None = None,
    desc: str = "episodes",
) -> tuple[Outcome, ControllerState]:
    """Run one episode per entry of ``cells``, sharded over ``mesh``, in chunks.

    Args:
        ctrl: the controller.
        cells: (n_episodes,) hidden truths (depth index, or n_depth for no nodule).
        key: PRNG key; episode i uses fold_in(key, i), so results do not depend on the
            chunk size or the number of devices.
        episode: ``(builder, params)``: ``builder(ctrl, params, key, cell) -> final
            ControllerState`` runs one episode (e.g. :func:`table_episode`,
            :func:`campaign_episode`); ``ctrl`` and the PyTree ``params`` (tables,
            campaign arrays, a phantom) are arguments of one jitted, vmapped, sharded
            program cached per (builder, sharding), so a module-level builder compiles
            once for every later call with the same shapes.
        chunk: episodes per compiled call (rounded up to a multiple of the devices).
        progress: show a tqdm progress bar.
        mesh: device mesh (default: every local device).
        desc: progress-bar label.

    Returns:
        (outcome of every episode, the final states of the last chunk).
    """
    try:
        builder, params = episode
    except (TypeError, ValueError):
        raise ValueError(f"episode: expected (builder, params), got {episode!r}") from None
    mesh = episode_mesh() if mesh is None else mesh
    cells = np.asarray(cells, np.int32)
    n = cells.shape[0]
    chunk = chunk_size(n, chunk, mesh.devices.size)
    sharding = NamedSharding(mesh, PartitionSpec("episodes"))
    compiled = _compiled_episodes(builder, sharding)

    def batched(keys, c):
        return compiled(ctrl, params, jax.device_put(keys, sharding),
                        jax.device_put(c, sharding))

    return run_chunks(ctrl, cells, key, batched, chunk=chunk, progress=progress, desc=desc)


def run_chunks(ctrl: Controller, cells, key, run, *, chunk: int, progress: bool = False,
               desc: str = "episodes") -> tuple[Outcome, ControllerState]:
    """The episodes of ``cells`` in chunks of ``chunk``: ``run(keys, cells)`` gives the
    final states of one chunk (padded to ``chunk`` with cell 0, so every call has one
    shape), episode i on ``fold_in(key, i)``; scored by :func:`outcome`.

    Returns:
        (outcome of every episode, the final states of the last chunk).
    """
    cells = np.asarray(cells, np.int32)
    n = cells.shape[0]
    parts, states, bar = [], None, None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=n, desc=desc, unit="ep")
    for start in range(0, n, chunk):
        idx = np.arange(start, min(start + chunk, n))
        idx_p = np.concatenate([idx, np.zeros(chunk - idx.size, idx.dtype)])  # one program
        keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(jnp.asarray(idx_p))
        states = run(keys, jnp.asarray(cells[idx_p]))
        out = outcome(ctrl, states, cells[idx_p])
        parts.append(Outcome(*(a[: idx.size] for a in out)))
        if bar is not None:
            bar.update(idx.size)
    if bar is not None:
        bar.close()
    return Outcome(*(np.concatenate(a) for a in zip(*parts, strict=True))), states


def chunk_size(n_episodes: int, chunk: int, n_devices: int) -> int:
    """Episodes per compiled call of :func:`run_batched`: ``chunk`` (at most
    ``n_episodes``) rounded up to a multiple of the devices. Two calls with the same
    chunk size and builder share one compiled program."""
    return max(n_devices, -(-min(chunk, n_episodes) // n_devices) * n_devices)


@functools.lru_cache(maxsize=64)
def _compiled_episodes(builder: EpisodeBuilder, sharding: NamedSharding):
    """One jitted, vmapped, sharded program per (builder, sharding), cached (a builder
    made per call, a ``functools.partial``, compiles per call and ages out)."""
    batched = jax.vmap(builder, in_axes=(None, None, 0, 0))
    return jax.jit(batched, in_shardings=(None, None, sharding, sharding),
                   out_shardings=sharding)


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

    out, _ = run_batched(ctrl, cells, key,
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


def trace_depth(key, depth_range_mm) -> Float[Array, ""]:
    """A continuous nodule depth (mm), uniform in ``depth_range_mm = (lo, hi)``, drawn
    from an episode's geometry key (independent of :func:`trace_geometry`'s draws)."""
    lo, hi = depth_range_mm[0], depth_range_mm[1]
    return lo + (hi - lo) * jax.random.uniform(jax.random.fold_in(key, 1), ())


def trace_surface(key, surface_kwargs: dict):
    """An episode's own uneven surface (``jaxpalp.sim.random_surface`` with
    ``surface_kwargs``), drawn from its geometry key (independent of
    :func:`trace_geometry`'s and :func:`trace_depth`'s draws)."""
    from ..sim import random_surface

    return random_surface(jax.random.fold_in(key, 2), **surface_kwargs)


def trace_episode(ctrl: Controller, params, key, cell, *, probe, lateral_protocol,
                  longitudinal_protocol, signal_params=None,
                  fresh_surface: tuple | None = None) -> ControllerState:
    """A trace-level episode: ``params = (phantom, depth of each cell in mm[, depth range[,
    fresh]])``.

    The phantom's one nodule slot gets the cell's depth (absent for the no-nodule cell),
    or, where the depth range ``(lo, hi)`` (mm) has ``hi > lo``, a depth drawn uniformly
    in it (:func:`trace_depth`), and a random position with a random lateral line
    (:func:`trace_geometry`); with ``fresh_surface`` (the ``(name, value)`` pairs of
    ``jaxpalp.sim.random_surface``'s keyword arguments) the phantom's surface is replaced
    by one drawn from the episode's key (:func:`trace_surface`) where the traced boolean
    ``fresh`` is True (its default), so that one program serves both kinds of episode
    (the phantom's surface must then have the drawn surface's shapes). The sweeps are
    simulated raw and processed by the signal pipeline
    (:func:`jaxpalp.studies.trace_sense.trace_sense`).
    """
    from .trace_sense import trace_sense

    phantom, depth_of_cell, *rest = params  # (phantom, depths): the grid depths
    k_geo, k_run = jax.random.split(key)
    geo = trace_geometry(k_geo, lateral_protocol.length_mm)
    depth = depth_of_cell[cell]
    if rest:
        span = rest[0]
        depth = jnp.where(span[1] > span[0], trace_depth(k_geo, span), depth)
    if fresh_surface is not None:
        own = trace_surface(k_geo, dict(fresh_surface))
        if len(rest) > 1:  # a traced choice between the drawn and the phantom's surface
            own = jax.tree.map(lambda a, b: jnp.where(rest[1], a, b), own, phantom.surface)
        phantom = phantom._replace(surface=own)
    ph = phantom._replace(
        nodule_depth_mm=depth[None],
        nodule_x_mm=geo.nodule_xy[0][None],
        nodule_y_mm=geo.nodule_xy[1][None],
        nodule_present=(cell < ctrl.grid.n_depth).astype(jnp.float32)[None],
    )
    sense = trace_sense(ctrl.grid, ph, probe, lateral_protocol, longitudinal_protocol,
                        geo.lateral_start, signal_params)
    return run_episode(ctrl, sense, k_run, sense_sees_state=True)


#: Trace-level builders by the identity of (probe, protocols, signal parameters), with
#: those objects kept alive: calls with the same objects share one compiled program.
_TRACE_BUILDERS: dict = {}


@functools.lru_cache(maxsize=1)
def _default_protocols():
    """The paper's (lateral, longitudinal) protocols, made once (one builder for them)."""
    from .. import sim

    return sim.lateral_protocol(), sim.longitudinal_protocol()


def _trace_builder(probe, lat_p, lon_p, signal_params, fresh_surface=None):
    k = (id(probe), id(lat_p), id(lon_p), id(signal_params), fresh_surface)
    if k not in _TRACE_BUILDERS:
        if len(_TRACE_BUILDERS) >= 8:
            _TRACE_BUILDERS.pop(next(iter(_TRACE_BUILDERS)))
        # the probe, the protocols and the surface's settings fix shapes (static); the
        # phantom is a traced argument
        _TRACE_BUILDERS[k] = ((probe, lat_p, lon_p, signal_params), functools.partial(
            trace_episode, probe=probe, lateral_protocol=lat_p, longitudinal_protocol=lon_p,
            signal_params=signal_params, fresh_surface=fresh_surface))
    return _TRACE_BUILDERS[k][1]


def _trace_program(probe, lat_p, lon_p, signal_params, fresh_surfaces, phantom,
                   depth_of_cell, span, key):
    """The builder and its parameters for :func:`trace_level`.

    Episodes on the phantom's surface and on fresh default surfaces share one program
    (a traced switch, :func:`trace_episode`) where the phantom's surface has the drawn
    surface's shapes, as a random surface of the same settings has: a study that runs
    both compiles the simulator, the signal pipeline and the controller once, not twice.
    A surface of other shapes (a flat one) gets a program without the switch.
    """
    kw = fresh_surfaces if isinstance(fresh_surfaces, dict) else {}
    drawn = jax.eval_shape(lambda k: trace_surface(k, kw), key)
    same = all(a.shape == np.shape(b) and a.dtype == jnp.asarray(b).dtype
               for a, b in zip(drawn, phantom.surface, strict=True))
    if fresh_surfaces is False and not same:
        return (_trace_builder(probe, lat_p, lon_p, signal_params, None),
                (phantom, depth_of_cell, span))
    if not same:  # fresh surfaces only: the phantom's is never read
        phantom = phantom._replace(surface=jax.tree.map(
            lambda a: jnp.zeros(a.shape, a.dtype), drawn))
    fresh = jnp.asarray(fresh_surfaces is not False)
    return (_trace_builder(probe, lat_p, lon_p, signal_params, tuple(sorted(kw.items()))),
            (phantom, depth_of_cell, span, fresh))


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
    depth_range_mm: tuple[float, float] | None = None,
    fresh_surfaces: bool | dict = False,
    **kwargs,
) -> tuple[Outcome, np.ndarray, ControllerState]:
    """Episodes on raw simulated sweeps (``jaxpalp.studies.trace_sense``), batched and sharded.

    Each episode places one nodule (its cell's depth, or a continuous depth drawn
    uniformly in ``depth_range_mm``; none for the no-nodule cell) at a random position
    of ``phantom`` with a random lateral line (:func:`trace_geometry`), on the phantom's
    surface (shared by every episode) or, with ``fresh_surfaces``, on a surface of its
    own (:func:`trace_surface`). One surface is a handful of independent patches where the
    nodules fall (a 100 mm square of a 15 mm correlation length): with the longitudinal zero
    at the sweep's start, where the relief up to the nodule biases the prominence, the
    figures of one surface's episodes spread more than those episodes alone would
    (``benchmarks/surface_spread.py``), so a figure meant for fresh sites is measured on
    fresh surfaces.

    Args:
        ctrl: the controller.
        phantom: a ``jaxpalp.sim.Phantom`` with one nodule slot (its depth / position /
            presence are replaced per episode).
        probe: a ``jaxpalp.sim.Probe`` (its stiffness follows the actions).
        cells: (n_episodes,) hidden truths (with ``depth_range_mm``, any cell below
            n_depth means "a nodule").
        key: PRNG key.
        lateral_protocol, longitudinal_protocol: sweep protocols (paper defaults).
        signal_params: ``jaxpalp.signal.SignalParams``.
        depth_range_mm: ``(lo, hi)`` in mm, e.g. ``(2.0, 8.0)``: continuous true depths
            (default: the cells' grid depths). Both designs share one compiled program
            when called with the same probe and protocol objects.
        fresh_surfaces: False (the phantom's surface), True (each episode its own
            ``jaxpalp.sim.random_surface`` with its defaults) or a dict of that function's
            keyword arguments (e.g. ``{"rms_mm": 0.2}``).
        **kwargs: for :func:`run_batched` (chunk, progress, mesh, desc).

    Returns:
        (outcomes, whose ``true_depth_mm`` holds each episode's true depth (mm, NaN
        without a nodule), true nodule (x, y) per episode in mm, shape (n_episodes, 2),
        the final states of the last chunk: all episodes when ``chunk`` >= their number).
    """
    default_lat, default_lon = _default_protocols()
    lat_p = default_lat if lateral_protocol is None else lateral_protocol
    lon_p = default_lon if longitudinal_protocol is None else longitudinal_protocol
    if depth_range_mm is not None and not (len(depth_range_mm) == 2
                                           and 0.0 < depth_range_mm[0] < depth_range_mm[1]):
        raise ValueError(f"depth_range_mm: expected (lo, hi) with 0 < lo < hi (mm), got "
                         f"{depth_range_mm!r}")
    depth_of_cell = jnp.asarray(list(ctrl.grid.depths) + [float(np.mean(ctrl.grid.depths))],
                                jnp.float32)
    span = jnp.asarray(depth_range_mm or (0.0, 0.0), jnp.float32)
    if fresh_surfaces is True:
        fresh_surfaces = {}
    if fresh_surfaces is not False and not isinstance(fresh_surfaces, dict):
        raise ValueError(f"fresh_surfaces: expected a bool or a dict of random_surface's "
                         f"keyword arguments, got {type(fresh_surfaces).__name__}")
    builder, params = _trace_program(probe, lat_p, lon_p, signal_params, fresh_surfaces,
                                     phantom, depth_of_cell, span, key)
    out, states = run_batched(ctrl, cells, key, episode=(builder, params), **kwargs)
    n = len(np.asarray(cells))
    keys = jax.vmap(lambda i: jax.random.split(jax.random.fold_in(key, i))[0])(jnp.arange(n))
    xy = np.asarray(jax.vmap(lambda k: trace_geometry(k, lat_p.length_mm).nodule_xy)(keys))
    if depth_range_mm is not None:
        depth = np.asarray(jax.vmap(lambda k: trace_depth(k, span))(keys), np.float64)
        out = out._replace(true_depth_mm=np.where(out.cell < ctrl.grid.n_depth, depth, np.nan))
    return out, xy, states
