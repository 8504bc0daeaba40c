"""The controller's side of a run log: what goes in, what identifies it, how it is replayed.

* :func:`observation`: the exact float32 (prominence N, x mm, y mm, peak width mm) a
  sweep's features feed to :meth:`jaxpalp.Controller.step` (and the run log stores);
* :func:`controller_fingerprint` / :func:`check_fingerprint`: what identifies a
  controller configuration, written to the log header and checked on resume;
* :func:`replay_state`: a log's logged observations through the same jitted step, in
  order, to the bit-identical controller state (each logged decision and belief checked);
* :func:`sweep_row` and :func:`action_dict`: one sweep's row of the live table and a
  decision as a JSON-able dict, the same for a live and a replayed sweep.

Observation model (paper, Algorithm 1 line 21): a lateral sweep reports y_n (probe y at
the force peak) and x_n (tactile prominence map at that instant); a longitudinal sweep
reports x_n only, and its peak's width (used by a controller with a width model,
:mod:`jaxpalp.width`).
"""

from __future__ import annotations

import hashlib
import math

import jax
import numpy as np

from jaxpalp import summary
from jaxpalp.controller import Action, Controller, ControllerState

from .rig import SweepCommand
from .runlog import jsonable

#: The belief fields of a "belief" record that a replay must reproduce exactly.
REPLAYED_BELIEF = ("p_nodule", "max_p_depth", "info_gain_nats")
#: The observation fields of a "sweep" record, in the order the controller takes them.
OBSERVATION_FIELDS = ("prominence_n", "x_mm", "y_mm", "peak_width_mm")


def observation(features, direction: str) -> tuple[float, float, float, float]:
    """The (prominence N, x mm, y mm, peak width mm) fed to the controller, as exact
    float32 values.

    NaN marks what the sweep did not measure (a longitudinal sweep's y, a lateral sweep's
    width, the width of features without one) or a sweep the pipeline flagged invalid (its
    prominence; the controller then rejects it).
    """
    def f32(v) -> float:
        v = np.asarray(v, np.float32)
        if v.shape != ():
            raise ValueError(f"features: expected scalar fields, got shape {v.shape}")
        return float(v)

    f = f32(features.prominence)
    valid = getattr(features, "valid", True)
    if not bool(np.all(np.asarray(valid))):
        f = math.nan
    x = f32(features.x_n)
    y = f32(features.y_n) if direction == "lateral" else math.nan
    width = getattr(features, "peak_width_mm", None)
    w = f32(width) if direction == "longitudinal" and width is not None else math.nan
    return f, x, y, w


def controller_fingerprint(ctrl: Controller) -> dict:
    """What identifies a controller configuration (checked by :func:`hw.runner.resume`)."""
    h = hashlib.sha256()
    for t in (ctrl.lateral, ctrl.longitudinal):
        h.update(t.family.encode())
        for a in (t.weights, t.means, t.scales):
            a = np.asarray(a)
            h.update(str((a.dtype, a.shape)).encode())
            h.update(a.tobytes())
    return {
        "rule": ctrl.rule,
        "thresholds": list(ctrl.thresholds),
        "max_sweeps": ctrl.max_sweeps,
        "p_nodule": ctrl.p_nodule,
        "fixed_index": ctrl.fixed_index,
        "depths_mm": ctrl.grid.depths.tolist(),
        "stiffnesses_nm_per_rad": ctrl.grid.stiffnesses.tolist(),
        "k_detect_nm_per_rad": ctrl.grid.k_detect,
        # nodes per stiffness level of the information-gain quadrature
        "eig_points": None if ctrl.eig is None else int(np.shape(ctrl.eig.nodes)[-1]),
        # the lateral sweeps' stiffness rule and the ambiguity waiver
        "lateral_rule": ctrl.lateral_rule,
        "ambiguous_sweeps": ctrl.ambiguous_sweeps,
        "lateral_eig_points": (None if ctrl.lateral_quad is None
                               else int(np.shape(ctrl.lateral_quad.nodes)[-1])),
        "tables_sha256": h.hexdigest(),
        "site_sha256": _site_digest(ctrl),
        "width_sha256": _digest(ctrl.width),
        "x_offset_sha256": _digest(None if ctrl.x_offset is None else (ctrl.x_offset,)),
    }


def _digest(arrays) -> str | None:
    """SHA-256 of a NamedTuple of arrays (dtype, shape and bytes of each), None for None."""
    if arrays is None:
        return None
    h = hashlib.sha256()
    for a in arrays:
        a = np.asarray(a)
        h.update(str((a.dtype, a.shape)).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _site_digest(ctrl: Controller) -> str | None:
    """SHA-256 of the controller's site effect (``jaxpalp.site``), None without one."""
    if ctrl.site is None:
        return None
    w = ctrl.site.within
    return _digest((w.weights, w.means, w.scales, ctrl.site.sigma, ctrl.site.nodes,
                    ctrl.site.log_prior))


#: Fingerprint fields added after logs were first written, with the value a log without
#: them was run under (the paper's lateral rule and stopping rule).
FINGERPRINT_DEFAULTS = {"lateral_rule": "fixed", "ambiguous_sweeps": 0,
                        "lateral_eig_points": None, "width_sha256": None,
                        "x_offset_sha256": None}


def check_fingerprint(logged: dict, ctrl: Controller) -> None:
    """Refuse a controller whose fingerprint differs from the logged one (a field that a
    log from before it lacks is compared with :data:`FINGERPRINT_DEFAULTS`).

    Raises:
        ValueError: ``controller.<field>: expected <logged> as logged, got <this one's>``.
    """
    have = jsonable(controller_fingerprint(ctrl))
    logged = {**FINGERPRINT_DEFAULTS, **logged}
    for k in logged:
        if logged[k] != have.get(k):
            raise ValueError(f"controller.{k}: expected {logged[k]!r} as logged, got "
                             f"{have.get(k)!r}")


def sweep_row(ctrl: Controller, state: ControllerState, cmd: SweepCommand, obs,
              compute_s: float) -> dict:
    """The last sweep's row (:func:`jaxpalp.summary.sweep_rows`) plus the command's start,
    the measured x_n / y_n (mm) and the compute latency (s)."""
    row = summary.sweep_rows(ctrl, state)[-1]
    row.update(start_mm=list(cmd.start_mm), x_n_mm=obs[1], y_n_mm=obs[2],
               compute_s=compute_s)
    return row


def action_dict(action: Action) -> dict:
    """A decision as logged: direction code (0 lateral, 1 longitudinal), stiffness index."""
    return {"direction": int(action.direction), "stiffness_index": int(action.stiffness_index)}


def _logged_observation(record: dict) -> tuple[float, float, float, float]:
    o = record["observation"]  # a log without widths: none measured
    return tuple(math.nan if o.get(k) is None else float(o[k]) for k in OBSERVATION_FIELDS)


def _check_decision(i: int, logged: dict, action: Action, go) -> None:
    if logged != action_dict(action) or not bool(go):
        raise ValueError(f"records[sweep {i}].action: expected {action_dict(action)} "
                         f"(continue={bool(go)}) from the controller, logged {logged}")


def _check_belief(i: int, row: dict, belief: dict) -> None:
    for k in REPLAYED_BELIEF:
        if jsonable(row[k]) != belief[k]:
            raise ValueError(f"records[belief {i}].{k}: expected {belief[k]!r} as logged, "
                             f"replayed {row[k]!r}")


def replay_state(controller: Controller, records: list[dict], seed: int):
    """The controller state after a log's sweep records, through the same jitted step.

    Each logged decision is checked against the controller's, and each logged belief
    (P(N), max P(d), IG) against the replayed one, exactly.

    Returns:
        (state, next action, continue flag, number of lateral sweeps, per-sweep rows).

    Raises:
        ValueError: a logged action or belief differs from the replay (another
            controller, or a corrupt log).
    """
    state = controller.init(jax.random.key(int(seed)))
    action, go = controller.next_action(state), True
    beliefs = {r["sequence"]: r for r in records if r["type"] == "belief"}
    n_lateral, rows = 0, []
    for i, rec in enumerate(r for r in records if r["type"] == "sweep"):
        if rec["sequence"] != i:
            raise ValueError(f"records: expected sweep sequence {i}, got {rec['sequence']}")
        _check_decision(i, rec["action"], action, go)
        obs = _logged_observation(rec)
        # the runner's executable (donating), so the replayed belief is bit for bit its own
        state, action, go = controller.step(state, action, *obs, donate=True)
        compute_s = beliefs[i].get("compute_s") if i in beliefs else None
        row = sweep_row(controller, state, SweepCommand.from_dict(rec["command"]), obs,
                        math.nan if compute_s is None else compute_s)
        if i in beliefs:
            _check_belief(i, row, beliefs[i])
        rows.append(row)
        n_lateral += rec["action"]["direction"] == 0
    return state, action, go, n_lateral, rows
