"""``jaxpalp calibrate``: the calibration protocol as a resumable campaign on any rig.

::

    jaxpalp calibrate --rig sim|replay:PATH|zmq:ENDPOINT|ros2:NAMESPACE --phantom MAP.json
                      --protocol paper|few-shot:N|sites:S,R|offsets[:T[,E]]
                      [--stiffness K,K,...]
                      [--conditions d2,...] [--seed N] [--block-by-stiffness]
                      --log DIR --out CAMPAIGN.nc [--resume] [--dry-run] [--collect]
    jaxpalp calibrate --plan PLAN.json --phantom MAP.json --log DIR --out CAMPAIGN.nc

The plan (:func:`jaxpalp.lab.calibration_design.make_plan` on the phantom map, or a saved plan:
``--plan`` runs the JSON that ``--dry-run --save-plan`` or ``jaxpalp transfer --plan N
--plan-out`` wrote, on the map it was placed on) is checked
against the safety limits before anything moves, then run by
:func:`hw.calibrate.run_calibration` (run log, features as sweeps arrive, progress bar
with the rig time left). ``--dry-run`` prints the plan's counts and rig-time estimate (and
``--list`` its sweeps, ``--save-plan`` its JSON) without a rig. ``--resume`` continues the
campaign of ``--log``: options not given are the log's, options given must match it.
``--collect`` writes the campaign of ``--log`` as it stands (a partial one has NaN where
nothing was measured) without sweeping. Without ``--phantom``, the shipped map of the
simulator's calibration phantom (``jaxpalp.lab.phantom_map.default_map``).

``--protocol offsets[:T[,E]]`` is the survey's offset protocol
(:mod:`jaxpalp.lab.offset_protocol`: lines at every E-th protocol offset from the map's
nodules, T trials each, and over its empty sites; stiffness levels default to
``jaxpalp.sim.offset_campaign.CAL_STIFFNESSES``); each sweep record holds its window
observations, and ``--out`` / ``--collect`` write them as an offset campaign (schema
``jaxpalp.offset_campaign``) that ``jaxpalp fit --offsets`` fits the survey's offset
model from.

Exit codes: 0 completed (campaign written), 3 stopped by a safety abort (resume after
looking), 1 rig error, 2 bad input (nothing moved), 130 interrupted (resume).
"""

from __future__ import annotations

import sys

from ._foxglove import add_foxglove_arguments, start_foxglove
from ._rig import curve_keys, map_sim_rig, safety

HELP = "run the calibration protocol on a rig into a campaign (resumable)"

#: Options that define the plan (stored in the log; on --resume a given one must match).
PLAN_OPTIONS = ("protocol", "stiffness", "conditions", "directions", "seed",
                "block_by_stiffness", "length", "speed", "plan")
#: The plan options a saved plan (``--plan``) fixes itself.
PLAN_FILE_EXCLUDES = ("protocol", "stiffness", "conditions", "directions", "seed",
                      "block_by_stiffness", "length", "speed")
#: Options of the rig and the estimate (stored; restored on --resume when not given).
RIG_OPTIONS = ("rig", "sim_model", "max_force", "sim_pace", "timeout", "watchdog",
               "curve_server_key", "curve_keyfile", "overhead")
#: Defaults of the options above (argparse's are None, so that --resume sees what is given).
DEFAULTS = {"protocol": "paper", "stiffness": None, "conditions": None,
            "directions": "lateral,longitudinal", "seed": 0, "block_by_stiffness": False,
            "length": 120.0, "speed": 30.0, "plan": None, "rig": "sim", "sim_model": "physics",
            "max_force": None, "sim_pace": 0.0, "timeout": 5.0, "watchdog": None,
            "curve_server_key": None, "curve_keyfile": None, "overhead": None}


def _floats(text: str | None, name: str):
    if text is None:
        return None
    try:
        return [float(v) for v in str(text).split(",") if v.strip()]
    except ValueError:
        raise ValueError(f"{name}: expected comma-separated numbers, got {text!r}") from None


def _names(text: str | None):
    return None if text is None else [v.strip() for v in str(text).split(",") if v.strip()]


def _resolve(args, stored: dict | None) -> None:
    """Fill the options: given ones (checked against the log's on --resume), the log's,
    then the defaults."""
    for k in PLAN_OPTIONS + RIG_OPTIONS:
        given = getattr(args, k)
        if stored is not None and k in stored:
            if given is not None and k in PLAN_OPTIONS and given != stored[k]:
                flag = "--" + k.replace("_", "-")
                raise ValueError(f"{flag}: the log {args.log} holds a campaign started with "
                                 f"{stored[k]!r}, got {given!r} (a log of another plan)")
            if given is None:
                given = stored[k]
        setattr(args, k, DEFAULTS[k] if given is None else given)


def _phantom(args, header: dict | None):
    from jaxpalp.lab.phantom_map import default_map, from_dict, load_map

    if args.phantom:
        return load_map(args.phantom)
    if header is not None:
        return from_dict(header["phantom"], "log.phantom")
    return default_map()


def _check_plan_file_options(args) -> None:
    """``--plan`` and the options that define a plan exclude each other."""
    if getattr(args, "plan", None) is None:
        return
    given = ["--" + k.replace("_", "-") for k in PLAN_FILE_EXCLUDES
             if getattr(args, k) is not None]
    if given:
        raise ValueError(f"--plan: the saved plan fixes its sweeps, order and seed; got "
                         f"{', '.join(given)} as well (drop them)")


def _saved_plan(args, phantom, header: dict | None):
    """The plan of ``--plan`` (on --resume: the one the log holds), on its phantom."""
    from jaxpalp.lab.calibration_plan import load_plan, plan_from_dict

    plan = (plan_from_dict(header["plan"], "log.plan") if header is not None
            else load_plan(args.plan))
    if plan.phantom != phantom.name:
        raise ValueError(f"--plan: {args.plan} was placed on the phantom {plan.phantom!r}, "
                         f"the map is {phantom.name!r} (pass its --phantom MAP.json)")
    # recorded in the log's options: what the plan is, not the unused defaults
    args.protocol, args.seed = plan.design, plan.seed
    args.block_by_stiffness = plan.block_by_stiffness
    args.stiffness = ",".join(f"{k:g}" for k in plan.stiffnesses)
    args.conditions, args.directions = ",".join(plan.conditions), ",".join(plan.directions)
    return plan


def _plan(args, phantom, header: dict | None = None):
    from jaxpalp.grid import PAPER_STIFFNESSES
    from jaxpalp.lab.calibration_design import make_plan

    if args.plan is not None:
        return _saved_plan(args, phantom, header)
    limits = safety(args)
    ks = _floats(args.stiffness, "--stiffness")
    if ks is None:
        from jaxpalp.lab.calibration_design import is_offset_design
        from jaxpalp.sim.offset_campaign import CAL_STIFFNESSES

        ks = CAL_STIFFNESSES if is_offset_design(args.protocol) else PAPER_STIFFNESSES
    return make_plan(
        phantom, args.protocol, stiffnesses=ks,
        conditions=_names(args.conditions), directions=_names(args.directions),
        seed=args.seed, block_by_stiffness=bool(args.block_by_stiffness),
        stiffness_range=limits.stiffness_range_nm_per_rad, length_mm=args.length,
        workspace_mm=(limits.x_range_mm, limits.y_range_mm),
        speed_mm_per_s=args.speed)


def make_rig(args, phantom):
    """The rig of ``--rig``: the map's simulated phantom, a run log to replay, or ZeroMQ."""
    spec = args.rig
    if spec == "sim":
        grid = tables = None
        if args.sim_model == "table":
            from .tables import load_tables

            grid, tables, _, _ = load_tables("synthetic")
        return map_sim_rig(args, phantom, grid, tables)
    if spec.startswith("replay:"):
        from hw.replay import ReplayRig

        return ReplayRig(spec[len("replay:"):])
    if spec.startswith("zmq:"):
        from jaxpalp.extras import import_extra

        import_extra("zmq", "rig")
        from hw.zmq import ZmqRig

        key = None if args.curve_server_key is None else args.curve_server_key.encode()
        pair = None if args.curve_keyfile is None else curve_keys(args.curve_keyfile)
        return ZmqRig(spec[len("zmq:"):], timeout_s=args.timeout,
                      watchdog_s=safety(args).watchdog_s, curve_server_key=key,
                      curve_keypair=pair)
    if spec.startswith("ros2:"):
        from ._rig import ros2_rig

        return ros2_rig(spec, args.timeout, safety(args))
    raise ValueError(f"--rig: expected sim, replay:PATH, zmq:ENDPOINT or ros2:NAMESPACE, got "
                     f"{spec!r}")


def _dry_run(args, plan, overhead: float) -> int:
    from jaxpalp.lab.calibration_design import is_offset_design, parse_design

    print(plan.describe(overhead))
    if is_offset_design(plan.design):
        from jaxpalp.lab.offset_protocol import offsets_of

        t, every = parse_design(plan.design)[1]
        for d in plan.directions:
            print(f"  {d} offsets (mm): {', '.join(f'{u:g}' for u in offsets_of(d, every))}; "
                  f"{t} trials each per stiffness and depth, {2 * t} over the empty sites")
    if args.list:
        for s in plan.sweeps:
            print(f"{s.sequence:5d} {s.direction:12s} K={s.stiffness:<5g} {s.condition:4s} "
                  f"trial {s.trial:2d} (site {s.site}, repeat {s.repeat}) over {s.target!r} "
                  f"from ({s.start_mm[0]:.1f}, {s.start_mm[1]:.1f}) mm")
    if args.save_plan:
        plan.save(args.save_plan)
        print(f"saved {args.save_plan}")
    return 0


def _save_offsets(log, out) -> None:
    """Write the offset campaign (its windows) of ``log`` to ``out``."""
    from hw.calibrate import offset_observations_from_log
    from hw.runlog import read_log
    from jaxpalp.sim.offset_campaign import save_offset_observations

    header, records, _ = read_log(log)
    obs = offset_observations_from_log(log)
    n = len([r for r in records if r["type"] == "sweep"])
    plan = header["plan"]
    save_offset_observations(obs, out, {
        "design": plan["design"], "seed": int(plan["seed"]), "phantom": plan["phantom"],
        "plan_fingerprint": header["plan_fingerprint"], "rig": header["rig"].get("kind", ""),
        "n_sweeps": n, "n_planned": len(plan["sweeps"])})
    print(f"saved {out}: {obs.f_n.size} windows of {n} of {len(plan['sweeps'])} "
          "sweeps (offset campaign)")


def _collect(args) -> int:
    from hw.calibrate import campaign_from_log
    from hw.runlog import read_log
    from jaxpalp.lab.calibration_design import is_offset_design
    from jaxpalp.sim.campaign_io import save_campaign

    if not args.out:
        raise ValueError("--collect: expected --out CAMPAIGN.nc")
    if is_offset_design(read_log(args.log)[0].get("plan", {}).get("design", "")):
        _save_offsets(args.log, args.out)
        return 0
    ds = campaign_from_log(args.log)
    save_campaign(ds, args.out)
    print(f"saved {args.out}: {ds.attrs['n_raw_kept']} of {ds.attrs['n_planned']} sweeps "
          f"measured ({int(ds['valid'].sum())} valid)")
    return 0


def run(args) -> int:
    """Plan, check, run (or resume), write the campaign; the exit code."""
    from jaxpalp.lab.calibration_plan import DEFAULT_OVERHEAD_S, format_duration

    if args.collect:
        return _collect(args)
    if args.log is None and not args.dry_run:
        raise ValueError("--log: expected a run log directory (or --dry-run)")
    header = None
    _check_plan_file_options(args)
    plan_given = args.plan is not None
    if args.resume:
        from hw.calibrate import check_log_header
        from hw.runlog import read_log

        header, _, _ = read_log(args.log)
        check_log_header(header)
    stored = None if header is None else header.get("options", {})
    if stored and stored.get("plan") is not None:
        # a campaign of a saved plan: the log holds the plan; its other options are the
        # plan's (given ones are refused above)
        stored = {k: v for k, v in stored.items() if k not in PLAN_FILE_EXCLUDES}
    if args.length is not None and str(args.protocol or "").startswith("offsets"):
        raise ValueError("--length: the offset protocol's sweeps are 108 mm, the length the "
                         "survey's offset model is calibrated at; drop --length")
    _resolve(args, stored)
    overhead = DEFAULT_OVERHEAD_S if args.overhead is None else float(args.overhead)
    phantom = _phantom(args, header)
    # a saved plan on --resume: the log's, unless --plan names a file (then the run checks
    # that file against the log's fingerprint)
    plan = _plan(args, phantom, header if args.plan is not None and not plan_given else None)
    plan = plan.with_zero(_zero(args, plan))
    if args.dry_run:
        return _dry_run(args, plan, overhead)
    from hw.calibrate import check_plan_safety, run_calibration
    from hw.errors import RigError

    limits = safety(args)
    check_plan_safety(plan, limits)
    options = {k: getattr(args, k) for k in PLAN_OPTIONS + RIG_OPTIONS}
    print(f"jaxpalp calibrate: {plan.describe(overhead)}", flush=True)
    try:
        rig = make_rig(args, phantom)
    except RigError as e:
        print(f"jaxpalp calibrate: rig error: {e}", file=sys.stderr)
        return 1
    try:
        fox = start_foxglove(args, "calibrate")
    except BaseException:
        rig.close()
        raise
    try:
        res = run_calibration(rig, plan, args.log, phantom=phantom, safety=limits,
                              resume=args.resume, progress=None if args.progress else False,
                              overhead_s=overhead, options=options,
                              longitudinal_zero=plan.longitudinal_zero)
    except RigError as e:
        print(f"jaxpalp calibrate: rig error: {e} (log kept in {args.log}; continue with "
              "--resume)", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"jaxpalp calibrate: interrupted (log kept in {args.log}; continue with "
              "--resume)", file=sys.stderr)
        return 130
    finally:
        rig.close()
        if fox is not None:
            fox.stop()
    if res.status == "aborted":
        a = res.abort
        left = plan.estimate_s(overhead) * (res.total - res.done) / max(res.total, 1)
        print(f"jaxpalp calibrate: sweep {a['sequence']} ABORTED ({a['cause']}): "
              f"{a['detail']}; {res.done} of {res.total} sweeps logged, about "
              f"{format_duration(left)} of rig time left; continue with --resume",
              file=sys.stderr)
        return 3
    print(f"jaxpalp calibrate: {res.done} of {res.total} sweeps logged in {args.log}")
    if args.out:
        from hw.calibrate import campaign_from_log
        from jaxpalp.lab.calibration_design import is_offset_design
        from jaxpalp.sim.campaign_io import save_campaign

        if is_offset_design(plan.design):
            _save_offsets(args.log, args.out)
            return 0
        ds = campaign_from_log(args.log)
        save_campaign(ds, args.out)
        n_flag = int((ds["quality"] != 0).sum())
        print(f"saved {args.out}: {int(ds['valid'].sum())} valid sweeps, {n_flag} with a "
              "quality flag")
    return 0


def _zero(args, plan) -> str:
    """Where the campaign's longitudinal sweeps find their zero: a resumed campaign's
    logged one; else ``--longitudinal-zero``; else the plan's own (a plan made for a model,
    ``jaxpalp transfer --plan``, says the model's); else over the nodule, the line's
    middle (the most accurate protocol measured: docs/results.md), except for the offset
    protocol, whose lines are not centred on their nodule and whose model is calibrated
    with the zero at the start (``--longitudinal-zero nodule`` refused there)."""
    zero = getattr(args, "longitudinal_zero", None)
    if args.resume:
        from hw.calibrate import logged_zero
        from hw.runlog import read_log

        logged = logged_zero(read_log(args.log)[0])
        if zero is not None and zero != logged:
            raise ValueError(f"--longitudinal-zero: the log's campaign finds its zero at "
                             f"{logged!r}, got {zero!r} (a resumed campaign keeps its own)")
        return logged
    offsets = str(plan.design).startswith("offsets")
    own = plan.longitudinal_zero
    if own is not None and zero is not None and zero != own:
        raise ValueError(f"--longitudinal-zero: the plan finds its zero at {own!r} (a plan "
                         f"made for a model of that zero), got {zero!r}; drop it")
    zero = zero or own or ("start" if offsets else "nodule")
    if zero != "start" and offsets:
        raise ValueError("--longitudinal-zero: the offset protocol finds its zero at the "
                         "sweep's start (its lines are not centred on the nodule); drop it")
    return zero


def add_arguments(p) -> None:
    """The ``calibrate`` options (plan options default to None: see ``DEFAULTS``)."""
    p.description = __doc__.splitlines()[0]
    p.add_argument("--rig", default=None, metavar="sim|replay:PATH|zmq:ENDPOINT|ros2:NS",
                   help="the rig: the simulator of the phantom map (default), a run log to "
                        "replay, a rig server's ZeroMQ endpoint, or a ROS 2 rig node's "
                        "namespace")
    p.add_argument("--phantom", default=None, metavar="MAP.json",
                   help="the phantom map (schema jaxpalp.phantom; default: the shipped map "
                        "of the simulator's calibration phantom)")
    p.add_argument("--protocol", default=None,
                   metavar="paper|few-shot:N|sites:S,R|offsets[:T[,E]]",
                   help="the design (default paper: 3,750 sweeps with the 15 levels; "
                        "offsets: the survey's offset protocol, T trials (default 8) at "
                        "every E-th offset (default 1))")
    p.add_argument("--plan", default=None, metavar="PLAN.json",
                   help="run a saved plan (schema jaxpalp.calibration_plan: --dry-run "
                        "--save-plan, or jaxpalp transfer --plan N --plan-out) instead of "
                        "a --protocol; it fixes the levels, conditions, order and seed")
    p.add_argument("--stiffness", default=None, metavar="K,K,...",
                   help="stiffness levels (Nm/rad; default the paper's 15)")
    p.add_argument("--conditions", default=None, metavar="C,C,...",
                   help="conditions (d2,d4,d6,d8,none; default: every one the map offers)")
    p.add_argument("--directions", default=None, metavar="D,D",
                   help="directions (default lateral,longitudinal)")
    p.add_argument("--seed", type=int, default=None,
                   help="seed of the sweep order (and of the simulated rig; default 0)")
    p.add_argument("--block-by-stiffness", action="store_true", default=None,
                   help="keep each level's sweeps together (levels in random order)")
    p.add_argument("--length", type=float, default=None, metavar="MM",
                   help="sweep length (mm, default 120)")
    p.add_argument("--speed", type=float, default=None, metavar="MM/S",
                   help="sweep speed (mm/s, default 30)")
    p.add_argument("--overhead", type=float, default=None, metavar="S",
                   help="rig time per sweep besides its periods, for the estimate (s; "
                        "default jaxpalp.lab.calibration_plan.DEFAULT_OVERHEAD_S)")
    p.add_argument("--log", default=None, metavar="DIR", help="run log directory")
    p.add_argument("--out", default=None, metavar="CAMPAIGN.nc",
                   help="where to write the campaign (schema jaxpalp.campaign)")
    p.add_argument("--resume", action="store_true",
                   help="continue the campaign of --log (nothing repeated, nothing lost)")
    p.add_argument("--dry-run", action="store_true",
                   help="print the plan's counts and rig-time estimate; move nothing")
    p.add_argument("--list", action="store_true", help="--dry-run: print every sweep")
    p.add_argument("--save-plan", default=None, metavar="PLAN.json",
                   help="--dry-run: save the plan (schema jaxpalp.calibration_plan)")
    p.add_argument("--collect", action="store_true",
                   help="write the campaign of --log as it stands (partial or not) to --out")
    p.add_argument("--longitudinal-zero", choices=("start", "nodule"), default=None,
                   help="where each longitudinal sweep finds its zero indentation: over "
                        "its target, the line's middle (default: the most accurate "
                        "protocol measured; palpate then uses it with the fitted model, "
                        "which fit records), or at its start (the paper's; the offset "
                        "protocol's always); a saved plan's own zero is its default, and a "
                        "resumed campaign keeps the logged one")
    add_foxglove_arguments(p, "the campaign")
    p.add_argument("--no-progress", dest="progress", action="store_false",
                   help="no progress bar (default: one on a terminal)")
    p.add_argument("--sim-model", choices=("table", "physics"), default=None,
                   help="simulated rig: the physics simulator (default) or prominences "
                        "sampled from the synthetic tables (fast)")
    p.add_argument("--max-force", type=float, default=None, metavar="N",
                   help="force limit (N) that aborts a sweep (default 15)")
    p.add_argument("--sim-pace", type=float, default=None, metavar="FACTOR",
                   help="simulated rig: a sweep takes FACTOR x its duration (0: as fast "
                        "as possible, default; 1: real time)")
    p.add_argument("--timeout", type=float, default=None, metavar="S",
                   help="zmq rig: reply / heartbeat timeout (s, default 5)")
    p.add_argument("--watchdog", type=float, default=None, metavar="S",
                   help="zmq rig: abort a sweep not finished S s after its announced "
                        "duration (default 10)")
    p.add_argument("--curve-server-key", default=None, metavar="Z85",
                   help="zmq rig: the server's CurveZMQ public key")
    p.add_argument("--curve-keyfile", default=None, metavar="FILE",
                   help="zmq rig: this client's CurveZMQ key pair (JSON; created if missing)")
