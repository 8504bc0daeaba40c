"""Trace-level closed-loop sensing: raw simulated sweeps through the signal pipeline.

:func:`trace_sense` builds a pure sensing function for
``run_episode(..., sense_sees_state=True)``: each action becomes a raw simulated sweep
(``jaxpalp.sim.simulate_raw``, 10 kHz force, 50 Hz position, 20 Hz tactile) processed by
``jaxpalp.signal.process_arrays`` (Savitzky–Golay, ALS baseline, prominence in P3,
tactile localisation), inside the episode's ``lax.while_loop``. It vmaps over episodes
(hidden nodules), so the honest, trace-level evaluation and the demo run batched.

Sweep placement (Algorithm 1's "region to explore"), in the phantom's frame (mm):

- lateral sweeps run along +y over ``length`` mm from ``lateral_start`` (x, y), the line
  the probe was put on at line 1; the palmar skin covers the nodule when it lies 0–20 mm
  on the -x side of the line (the calibrated shifts);
- longitudinal sweeps run along x (tip trailing) through the current estimate (x_n, y_n)
  of the controller state, centred on it; before any estimate, through the lateral line's
  middle.

Under ``vmap`` both sweep kinds are simulated at every step and the action's one kept
(``jnp.where``); this doubles the simulation cost but keeps the loop a single program.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ..controller import LATERAL, Action, ControllerState
from ..grid import Grid


def trace_sense(
    grid: Grid,
    phantom,
    probe,
    lateral_protocol,
    longitudinal_protocol,
    lateral_start_mm: Float[Array, "2"],
    signal_params=None,
):
    """A sensing function ``(key, action, state) -> (prominence, x_n, y_n, width)``.

    Args:
        grid: the controller's grid (its stiffness levels are the probe's settings).
        phantom: a ``jaxpalp.sim.Phantom`` (with the hidden nodule, or none).
        probe: a ``jaxpalp.sim.Probe`` (its stiffness is replaced per action).
        lateral_protocol, longitudinal_protocol: ``jaxpalp.sim.Protocol``s (static).
        lateral_start_mm: (2,) start of the lateral sweep line (mm).
        signal_params: ``jaxpalp.signal.SignalParams`` (default constants).

    Returns:
        The sensing function; x_n and y_n are NaN where a sweep does not measure them
        (y_n of a longitudinal sweep); width is the longitudinal peak's width (mm,
        ``SweepFeatures.peak_width_mm``), NaN for a lateral sweep.
    """
    from ..signal import SignalParams, process_arrays
    from ..sim import simulate_raw

    params = SignalParams() if signal_params is None else signal_params
    levels = jnp.asarray(grid.stiffnesses, jnp.float32)
    lat_p, lon_p = lateral_protocol, longitudinal_protocol
    start_lat = jnp.asarray(lateral_start_mm, jnp.float32)
    streams = {}
    for name, p in (("lateral", lat_p), ("longitudinal", lon_p)):
        streams[name] = (
            jnp.asarray(p.force_time(), jnp.float32),
            jnp.asarray(p.position_time(), jnp.float32),
            jnp.asarray(p.tactile_time(), jnp.float32),
        )
    taxels = jnp.asarray(np.asarray(probe.taxel_positions_mm), jnp.float32)

    def features(raw, name, protocol, stiffness):
        t_f, t_p, t_t = streams[name]
        return process_arrays(
            t_f, raw.force_n, t_p, raw.x_mm, raw.y_mm, jnp.float32(protocol.speed_mm_s),
            t_t, raw.tactile, taxels, 1.0, direction=name, params=params,
            nan_free=True,  # the simulator's streams have no gaps
            stiffness=stiffness,  # the tactile fit's joint deflection, as on the rig
        )

    def sense(key, action: Action, state: ControllerState):
        pr = probe.with_stiffness(levels[action.stiffness_index])
        # longitudinal line: centred on the estimate, else on the lateral line's middle
        centre = jnp.stack([
            jnp.where(state.localised[0], state.x, start_lat[0]),
            jnp.where(state.localised[1], state.y, start_lat[1] + 0.5 * lat_p.length_mm),
        ])
        s = lon_p.sweep_sign
        start_lon = jnp.stack([centre[0] - s * 0.5 * lon_p.length_mm, centre[1]])
        k = pr.stiffness
        f_lat = features(simulate_raw(key, phantom, pr, lat_p, start_lat), "lateral", lat_p, k)
        f_lon = features(simulate_raw(key, phantom, pr, lon_p, start_lon), "longitudinal",
                         lon_p, k)
        lateral = action.direction == LATERAL
        prom = jnp.where(lateral, f_lat.prominence, f_lon.prominence)
        x = jnp.where(lateral, f_lat.x_n, f_lon.x_n)
        y = jnp.where(lateral, f_lat.y_n, jnp.nan)
        return prom, x, y, jnp.where(lateral, jnp.nan, f_lon.peak_width_mm)

    return sense
