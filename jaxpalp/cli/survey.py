"""``jaxpalp survey``: find every nodule in an area of a specimen (none, one or several),
with depth and confidence.

::

    jaxpalp survey --rig sim|replay:PATH|zmq:ENDPOINT|ros2:NAMESPACE --phantom MAP.json
                   --area X0,X1,Y0,Y1 --log DIR [--model M.nc] [--budget-s S]
                   [--depth-phase palpation|area] [--resume] [--view] [--foxglove] [--json]

The surveyor (:class:`jaxpalp.survey.Surveyor`: the area belief, the planner by expected
information per second of rig time) drives the rig through :func:`hw.survey.run_survey`
(the run log, the safety limits, the shared sweep executor, progress). ``--resume``
continues the survey of ``--log`` (its options are the log's). ``--view`` serves the
live page of the log and ``--foxglove`` publishes it to Foxglove (the P(nodule) map after
each sweep among it: :mod:`hw.foxglove.survey`) while the survey runs. ``--json`` prints one
object last: ``{"nodules": [{"x_mm", "y_mm", "depth_mm", "depth_interval_90_mm",
"p_nodule"}, ...], "sweeps", "rig_time_s", "stopped": "decided" | "budget"}``, nodules
sorted by P(nodule). A found nodule's depth comes from its depth phase
(:mod:`jaxpalp.survey.depth`: the controller ``jaxpalp palpate`` runs by default, on
longitudinal sweeps through the nodule's centre) unless ``--depth-phase area``.

Bad input (exit 2, nothing moved): an area outside the phantom or narrower than one
sweep's footprint, a budget <= 0, a model without the offset axis (the message says how
to get one), a map whose nodules overlap or lie closer than the survey's separation.
Exit codes otherwise as ``palpate``: 0 completed, 3 safety abort, 1 rig error, 130
interrupted (resume).
"""

from __future__ import annotations

import sys

from ._foxglove import add_foxglove_arguments, start_foxglove
from ._rig import run_on_rig

HELP = "survey an area: every nodule in it, with depth and confidence (resumable)"

#: Options stored in the log (a resumed survey is rebuilt from them).
STORED = ("rig", "phantom", "area", "model", "budget_s", "seed", "expected_nodules",
          "cell_mm", "max_force", "timeout", "depth_phase")
#: ``--depth-phase`` choices: a found nodule's depth by palpate's controller (the depth
#: phase, :mod:`jaxpalp.survey.depth`) or by the area belief (a log without the option).
DEPTH_PHASES = ("palpation", "area")
#: The narrowest area side (mm): one sweep's window and a nodule's diameter.
MIN_AREA_MM = 16.0
#: Nodules the belief's cells assume at least this far apart (mm).
MIN_SEPARATION_MM = 25.0


def _area(text: str):
    import argparse
    import math

    try:
        v = [float(t) for t in text.split(",")]
    except ValueError:
        v = []
    if len(v) != 4 or not all(math.isfinite(t) for t in v):
        raise argparse.ArgumentTypeError(f"expected X0,X1,Y0,Y1 in mm, got {text!r}")
    return tuple(v)


def add_arguments(p) -> None:
    p.add_argument("--rig", default="sim", metavar="sim|replay:PATH|zmq:ENDPOINT|ros2:NS",
                   help="the rig (default: the simulator on --phantom), a run log to "
                        "replay, a rig server's ZeroMQ endpoint or a ROS 2 rig node's "
                        "namespace")
    p.add_argument("--phantom", default=None, metavar="MAP.json",
                   help="the specimen's phantom map (schema jaxpalp.phantom): its extent, "
                        "and for the simulated rig its nodules and surface")
    p.add_argument("--area", type=_area, default=None, metavar="X0,X1,Y0,Y1",
                   help="the area to survey (mm)")
    p.add_argument("--log", default=None, metavar="DIR", help="run log directory")
    p.add_argument("--calibrate-offsets", default=None, metavar="OUT.nc",
                   help="instead of surveying: run the offset protocol in the simulator "
                        "(every direction x stiffness x depth x offset, --trials each, key "
                        "--seed) and write the fitted offset model (the shipped one: --seed "
                        "2027 --trials 8)")
    p.add_argument("--trials", type=int, default=8, metavar="N",
                   help="--calibrate-offsets: trials per (direction, stiffness, depth, offset)")
    p.add_argument("--model", default=None, metavar="M.nc",
                   help="offset likelihood (schema jaxpalp.offset_model; default: the shipped "
                        "one fitted on the simulator)")
    p.add_argument("--budget-s", type=float, default=None, metavar="S",
                   help="rig-time budget (s)")
    p.add_argument("--expected-nodules", type=float, default=2.0, metavar="N",
                   help="the prior's expected number of nodules in the area (default 2)")
    p.add_argument("--cell-mm", type=float, default=2.0, metavar="MM",
                   help="cell size (mm; the model's offset step)")
    p.add_argument("--depth-phase", choices=DEPTH_PHASES, default="palpation",
                   help="a found nodule's depth: palpation (default): longitudinal sweeps "
                        "through its centre with what jaxpalp palpate runs by default (the "
                        "shipped fitted model and site effect, rule eig, the zero found over "
                        "the nodule); area: the area belief's own (the offset likelihood)")
    p.add_argument("--seed", type=int, default=0, help="seed of the simulated rig")
    p.add_argument("--max-force", type=float, default=None, metavar="N",
                   help="force limit (N) that aborts a sweep (default 15)")
    p.add_argument("--timeout", type=float, default=5.0, metavar="S",
                   help="networked rig: reply timeout (s)")
    p.add_argument("--resume", action="store_true", help="continue the survey of --log")
    p.add_argument("--view", action="store_true",
                   help="serve the live view of --log while the survey runs")
    add_foxglove_arguments(p, "the survey")
    p.add_argument("--json", action="store_true",
                   help="print the result as one JSON object last (progress to stderr)")


def _surveyor(o: dict):
    import math

    import numpy as np

    from jaxpalp.survey import Surveyor
    from models.offset import load_default_offset_table, load_offset_table

    table = load_default_offset_table() if o.get("model") is None else \
        load_offset_table(o["model"])
    depths = np.round(np.arange(2.0, 8.0001, 0.2), 1)
    budget = o.get("budget_s")
    if budget is not None and not (math.isfinite(budget) and budget > 0):
        raise ValueError(f"--budget-s: expected a rig-time budget > 0 s, got {budget}")
    ctrl = None
    if o.get("depth_phase", "area") == "palpation":
        from .tables import survey_depth_controller

        ctrl = survey_depth_controller()
    return Surveyor(table.to_likelihood(depths), o["area"], cell_mm=o["cell_mm"],
                    expected_nodules=o["expected_nodules"], budget_s=budget,
                    depth_controller=ctrl)


def surveyor_of_header(header: dict):
    """A fresh surveyor from a survey log's header (its stored options): what
    ``--resume`` and the live view's map replay the logged sweeps through."""
    o = header["options"]
    return _surveyor(dict(o, area=tuple(o["area"])))


def check_area(area, m) -> None:
    """Raise ``ValueError`` for an area that is not inside the phantom map, or narrower
    than :data:`MIN_AREA_MM`."""
    x0, x1, y0, y1 = area
    if x1 - x0 < MIN_AREA_MM or y1 - y0 < MIN_AREA_MM:
        raise ValueError(f"--area: expected an area at least {MIN_AREA_MM} mm on each side "
                         f"(one sweep's window and a nodule), got {x1 - x0:g} x {y1 - y0:g} mm")
    if not (m.contains(x0, y0) and m.contains(x1, y1)):
        (ox, oy), (sx, sy) = m.origin_mm, m.size_mm
        raise ValueError(f"--area: expected inside the phantom [{ox:g}, {ox + sx:g}] x "
                         f"[{oy:g}, {oy + sy:g}] mm, got {list(area)}")


def _calibrate_offsets(args) -> int:
    import jax

    from jaxpalp.sim.offset_campaign import offset_campaign
    from models.offset import fit_offset_table, save_offset_table

    def progress(done, total):
        print(f"offset campaign: {done}/{total} sweeps of a direction", file=sys.stderr,
              flush=True)

    obs = offset_campaign(jax.random.key(args.seed), n_trials=args.trials, progress=progress)
    table = fit_offset_table(obs, meta={"source": f"jaxpalp.sim.offset_campaign.offset_campaign"
                                                  f"(key({args.seed}), n_trials={args.trials})"})
    save_offset_table(table, args.calibrate_offsets)
    print(f"jaxpalp survey: offset model written to {args.calibrate_offsets} "
          f"({obs.f_n.size} windows)", file=sys.stderr)
    return 0


def run(args) -> int:
    import json

    if args.calibrate_offsets is not None:
        return _calibrate_offsets(args)
    if args.log is None:
        raise ValueError("--log: expected a run log directory")

    from hw.runlog import read_log
    from hw.safety import SafetyLimits
    from hw.survey import resume, run_survey
    from jaxpalp.lab.phantom_map import load_map
    from jaxpalp.lab.specimen import check_separation

    out = sys.stderr if args.json else sys.stdout

    def emit(line: str) -> None:
        print(line, file=out, flush=True)

    if args.resume:
        header, _, _ = read_log(args.log)
        o = dict(header.get("options", {}))
        o["area"] = tuple(o["area"])
    else:
        if args.phantom is None or args.area is None:
            raise ValueError("--phantom and --area: expected both for a new survey")
        o = {k: getattr(args, k) for k in STORED}
    m = load_map(o["phantom"])
    check_separation(m.nodules, MIN_SEPARATION_MM)
    check_area(o["area"], m)
    s = _surveyor(o)
    over = {"max_force_n": o.get("max_force")}
    limits = SafetyLimits(**{k: v for k, v in over.items() if v is not None})
    rig = _make_rig(o, m, limits)
    view = _view(args)
    try:
        fox = start_foxglove(args, "survey", make_surveyor=surveyor_of_header)
    except BaseException:
        rig.close()
        if view is not None:
            view.stop()
        raise
    def job():
        if args.resume:
            return resume(args.log, rig, surveyor_of_header, progress=emit)
        emit(f"jaxpalp survey: rig {rig.describe()['kind']}, area {list(o['area'])}, "
             f"{s.grid.cx_mm.size} cells, log {args.log}")
        return run_survey(rig, s, args.log, header={"options": o}, safety=limits,
                          progress=emit)

    res, rc = run_on_rig("survey", args.log, rig, job, (view, fox))
    if rc is not None:
        return rc
    if args.json:
        json.dump(res.result, sys.stdout)
        sys.stdout.write("\n")
    return 0 if res.status == "completed" else 3


def _view(args):
    if not args.view:
        return None
    from hw.view import ViewServer

    view = ViewServer(args.log, 8765, wait=True, make_surveyor=surveyor_of_header).start()
    print(f"jaxpalp survey: live view {view.url}", file=sys.stderr, flush=True)
    return view


def _make_rig(o: dict, m, limits):
    rig = o["rig"]
    if rig == "sim":
        from hw.simrig import SimRig
        from jaxpalp.lab.phantom_map import to_sim_phantom

        return SimRig(seed=o["seed"], model="physics", safety=limits,
                      tissue_id=m.tissue_id or "sim-ecoflex-00-10", phantom=to_sim_phantom(m))
    if rig.startswith("replay:"):
        from hw.replay import ReplayRig

        return ReplayRig(rig.split(":", 1)[1])
    if rig.startswith("zmq:"):
        from hw.zmq import ZmqRig

        return ZmqRig(rig.split(":", 1)[1], timeout_s=o.get("timeout", 5.0),
                      watchdog_s=limits.watchdog_s, safety=limits)
    if rig.startswith("ros2:"):
        from ._rig import ros2_rig

        return ros2_rig(rig, o.get("timeout", 5.0), limits)
    raise ValueError(f"--rig: expected sim, replay:PATH, zmq:ENDPOINT or ros2:NAMESPACE, got "
                     f"{rig!r}")
