"""``jaxpalp evaluate``: the paper's evaluation in simulation, written as a report.

The study is :func:`fitting.policy_study.run_study`; this module chooses its inputs (the
model, the KDE route's training campaign, the held-out campaign) from the options and
writes ``report.md``, ``summary.json`` and the figures (:func:`write_report`; the figures
need the ``plot`` extra).
"""

from __future__ import annotations

import sys

from .tables import add_site_argument, add_zero_argument, resolve_zero, site_fit

HELP = "the paper's evaluation in simulation (report)"


def write_report(study, out_dir) -> dict:
    """Write ``summary.json``, ``report.md`` and the figures of a study into ``out_dir``.

    Args:
        study: a :class:`fitting.policy_study.Study`.
        out_dir: the output folder (created).

    Returns:
        The results as written to summary.json (with "figures" and the trace-level
        markdown).
    """
    import json
    from pathlib import Path

    from .report import markdown_report, plot_palpations, plot_tradeoff, trace_markdown

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    results = dict(study.results)
    figures = []
    for rule, palpations in study.palpations.items():
        name = f"fig14_{rule}.png"
        plot_palpations(palpations, study.depths_mm, str(out_dir / name),
                        f"mixture likelihoods, {rule} rule: P(d) after each sweep, IG, K")
        figures.append(name)
    results["figures"] = figures
    if results.get("trace"):
        results["trace"] = {**results["trace"], "markdown": trace_markdown(results["trace"])}
    if results.get("tradeoff"):
        plot_tradeoff(results["tradeoff"], str(out_dir / "tradeoff.png"))
    (out_dir / "summary.json").write_text(json.dumps(results, indent=1, default=float))
    (out_dir / "report.md").write_text(markdown_report(results))
    return results


#: The options that make one process of a job (not passed on by ``--processes``).
_JOB_OPTIONS = ("processes", "coordinator", "num_processes", "process_id")


def _child_argv(args) -> list[str]:
    """``evaluate`` and the options of ``args`` that differ from their defaults, without
    the job's own: the command line of each process ``--processes`` starts."""
    import argparse

    p = argparse.ArgumentParser(add_help=False)
    add_arguments(p)
    argv = ["evaluate"]
    for a in p._actions:
        v = getattr(args, a.dest, a.default)
        if not a.option_strings or a.dest in _JOB_OPTIONS or v == a.default:
            continue
        argv += [a.option_strings[-1]] if a.nargs == 0 else [a.option_strings[-1], str(v)]
    return argv


def _join_job(args) -> int:
    """Join the jax.distributed job the options name (before any backend starts); this
    process's index (0 without a job)."""
    given = [args.coordinator is not None, args.num_processes is not None,
             args.process_id is not None]
    if not any(given):
        return 0
    if not all(given):
        raise ValueError("--coordinator, --num-processes and --process-id: give all three "
                         "(or --processes N for a local job)")
    from fitting.distributed import initialize

    return initialize(args.coordinator, args.num_processes, args.process_id)[0]


def run(args) -> int:
    """``jaxpalp evaluate``: run the study, write the report, print the overall lines."""
    if args.processes is not None:
        if args.processes < 1 or args.coordinator is not None:
            raise ValueError(f"--processes: expected an int >= 1 and no --coordinator (it "
                             f"starts its own local job), got {args.processes}")
        if args.processes > 1:
            from fitting.distributed import launch_local

            return launch_local(_child_argv(args), args.processes)
    rank = _join_job(args)

    import jax

    import models
    from fitting.data import from_campaign, load_calibration
    from fitting.distributed import campaign
    from fitting.policy_study import EvalConfig, run_study
    from jaxpalp.controller import RULES, Thresholds
    from jaxpalp.io import machine_description
    from jaxpalp.sim.campaign_io import load_campaign

    host = machine_description()
    if jax.process_count() > 1:
        host += f"; {jax.process_count()} processes (jax.distributed)"
    rules = tuple(args.rules.split(",")) if args.rules else RULES
    for r in rules:
        if r not in RULES:
            raise ValueError(f"--rules: expected names from {RULES}, got {r!r}")
    # "auto": over the nodule for the trace level of the shipped model (calibrated so)
    args.longitudinal_zero = resolve_zero(args.longitudinal_zero,
                                          not args.model and args.trace_only)
    if args.longitudinal_zero != "start" and not args.trace_only:
        raise ValueError("--longitudinal-zero nodule: only with --trace-only (the prominence "
                         "level's campaigns use the paper's zero at the start)")
    n_trials = 8 if args.reduced else 25
    progress = sys.stderr.isatty()
    if args.model:
        from fitting.persist import load

        model, model_name = load(args.model), args.model
    else:
        zero = args.longitudinal_zero
        model = models.load_default(zero)
        model_name = f"shipped {models.SHIPPED[zero][0]} (synthetic)"
    kde, test_ds = None, None
    if args.trace_only:
        pass  # the trace level simulates its own sweeps: no campaign, no KDE route
    elif not args.no_kde:
        if args.calibration:
            calib = load_calibration(args.calibration)
        else:
            print(f"simulating the training campaign (seed {args.train_seed}) for the KDE route",
                  file=sys.stderr)
            calib = from_campaign(campaign(jax.random.key(args.train_seed), n_trials=n_trials,
                                           progress=progress).dataset)
        kde = models.fit_kde(calib)
    if args.trace_only:
        pass
    elif args.test_campaign:
        test_ds = load_campaign(args.test_campaign)
    else:
        print(f"simulating the held-out campaign (seed {args.test_seed})", file=sys.stderr)
        test_ds = campaign(jax.random.key(args.test_seed), n_trials=n_trials,
                           progress=progress).dataset
    from models.position import position_fit_of
    from models.width import width_fit_of

    own_site = site_fit(args.site_effect, not args.model, args.longitudinal_zero,
                        args.model or None)
    cfg = EvalConfig(
        site_fit=own_site,
        width_fit=(width_fit_of(model) if own_site is not None
                   and args.site_effect == "default" else None),
        position_fit=position_fit_of(model),
        longitudinal_zero=args.longitudinal_zero,
        episodes_per_case=args.episodes_per_case or (100 if args.reduced else 2000),
        rules=rules,
        likelihoods=("mixture",) if args.no_kde or args.trace_only else ("mixture", "kde"),
        thresholds=Thresholds(args.p_nodule_th, args.p_depth_th, args.info_gain_th),
        seed=args.seed,
        threshold_sweep=not args.no_tradeoff,
        trace_episodes_per_case=args.trace_episodes_per_case if args.trace_episodes_per_case
        is not None else (2 if args.reduced else 20),
        progress=progress,
        prominence=not args.trace_only,
        lateral_rule=args.lateral_rule,
        ambiguous_sweeps=args.ambiguous_sweeps,
    )
    study = run_study(model, kde, args.train_seed, test_ds, args.test_seed, cfg,
                      machine=host, model_name=model_name)
    if rank != 0:  # every process holds the whole study; process 0 writes it
        from fitting.distributed import shutdown

        shutdown()
        return 0
    results = write_report(study, args.out)
    for k, s in results["prominence"].items():
        o = s["overall"]
        print(f"{k:<22} detection {o.get('detection_rate', float('nan')):.4f}  "
              f"false pos. {o.get('false_positive_rate', float('nan')):.4f}  depth RMSE "
              f"{o.get('depth_rmse_mm', float('nan')):.3f} mm  median sweeps "
              f"{o.get('sweeps_median', float('nan')):.1f}")
    for design, by_rule in results.get("trace", {}).get("designs", {}).items():
        for rule, s in by_rule.items():
            o = s["overall"]
            print(f"trace {design:<10} {rule:<12} detection "
                  f"{o.get('detection_rate', float('nan')):.3f}  depth RMSE "
                  f"{o.get('depth_rmse_mm', float('nan')):.3f} mm  90 % coverage "
                  f"{o.get('coverage_90', float('nan')):.3f}  median sweeps "
                  f"{o.get('sweeps_median', float('nan')):.1f}")
    print(f"report written to {args.out}/report.md")
    if jax.process_count() > 1:
        from fitting.distributed import shutdown

        shutdown()
    return 0


def add_arguments(p) -> None:
    """The ``evaluate`` options."""
    from jaxpalp.controller import LATERAL_RULES

    from .palpate import add_detection_arguments

    add_detection_arguments(p, LATERAL_RULES)
    p.add_argument("--model", help="fitted model .nc (default: the shipped synthetic model)")
    p.add_argument("--calibration", help="training campaign .nc or CSV for the KDE route "
                   "(default: simulate it with --train-seed)")
    p.add_argument("--test-campaign", help="held-out campaign .nc (default: simulate it)")
    p.add_argument("--train-seed", type=int, default=0, help="training campaign seed (0)")
    p.add_argument("--test-seed", type=int, default=1, help="held-out campaign seed (1)")
    p.add_argument("--episodes-per-case", type=int, default=0,
                   help="episodes per case (default 2000; 100 with --reduced)")
    p.add_argument("--rules", help="comma-separated rules (default: all four)")
    p.add_argument("--trace-episodes-per-case", type=int, default=None,
                   help="trace-level episodes per case (default 20; 2 with --reduced; 0: none)")
    p.add_argument("--trace-only", action="store_true",
                   help="only the trace level (calibrated and uniform depths): no campaign, "
                   "no prominence level, no threshold sweep")
    p.add_argument("--no-kde", action="store_true", help="skip the KDE route")
    p.add_argument("--no-tradeoff", action="store_true", help="skip the threshold sweep")
    p.add_argument("--reduced", action="store_true", help="small campaigns and episode counts")
    p.add_argument("--seed", type=int, default=0, help="episode PRNG seed (0)")
    p.add_argument("--p-nodule-th", type=float, default=0.8)
    p.add_argument("--p-depth-th", type=float, default=0.7)
    p.add_argument("--info-gain-th", type=float, default=0.02)
    p.add_argument("--out", default="evaluation", help="output folder (default ./evaluation)")
    add_site_argument(p, "the trace level runs each rule with it too ('<rule>+site'), and "
                         "with the model's peak-width term ('<rule>+site+width')")
    add_zero_argument(p, auto=True)
    job = p.add_argument_group(
        "processes and hosts (jax.distributed: each process simulates its share of the "
        "campaigns and runs its share of the prominence-level episodes; process 0 writes "
        "the report)")
    job.add_argument("--processes", type=int, default=None, metavar="N",
                     help="run as N local processes on loopback")
    job.add_argument("--coordinator", default=None, metavar="HOST:PORT",
                     help="the job's coordinator (process 0's host and a free port)")
    job.add_argument("--num-processes", type=int, default=None, metavar="N",
                     help="processes in the job")
    job.add_argument("--process-id", type=int, default=None, metavar="I",
                     help="this process's index (0 .. N - 1)")
