"""``jaxpalp transfer SOURCE.nc NEW_CALIBRATION --out NEW.nc``: few-shot transfer of a fitted
likelihood model to a new tissue (:func:`fitting.transfer.transfer`).

NEW_CALIBRATION is a tidy CSV (``direction,stiffness_nm_per_rad,depth_mm,prominence_n``;
empty depth = no nodule) or a campaign ``.nc``; single sweeps per cell are accepted.

With a covariate model (``fitting.transfer.fit_covariate_model``) and ``--phantom MAP.json``
(``jaxpalp.lab.phantom_map``): without NEW_CALIBRATION, the zero-shot model of the described
phantom (``fitting.transfer.zero_shot``: no sweeps, the latent tissue effect integrated
over its population spread); with it, the few-shot transfer conditioned on the phantom's
covariates (``fitting.transfer.few_shot_transfer``). With ``--plan N --plan-out
PLAN.json`` (and no NEW_CALIBRATION), the active few-shot plan instead: the N sweeps that
pin the phantom's latent tissue effect fastest (``fitting.transfer.active_plan``), placed
on the map as a calibration plan that ``jaxpalp calibrate --plan PLAN.json`` runs; what it
measured then goes back in as NEW_CALIBRATION.
"""

from __future__ import annotations

#: ``--plan-tau-floor``'s default (benchmarks/results/transfer_active.md).
PLAN_TAU_FLOOR = 0.25

HELP = "transfer a fitted likelihood model to a new tissue from a few sweeps or a phantom map"


def run(args) -> int:
    """``jaxpalp transfer``: transfer (or zero-shot), save, and print the tissue parameters
    per direction."""
    if args.new_calibration is None and args.phantom is None:
        raise SystemExit("jaxpalp transfer: expected NEW_CALIBRATION, --phantom MAP.json, "
                         "or both")
    # (getattr: a Namespace built by hand without the plan's options is a plain transfer)
    if getattr(args, "plan", None) is not None:
        return _active_plan(args)
    if getattr(args, "plan_out", None) is not None:
        raise SystemExit("jaxpalp transfer: --plan-out needs --plan N")
    if args.out is None:
        raise SystemExit("jaxpalp transfer: expected --out NEW.nc (or --plan N --plan-out "
                         "PLAN.json)")
    from models.fitted import read_netcdf, write_netcdf
    from models.hierarchical import TISSUE_PARAMS

    source = read_netcdf(args.source)
    _check_zero(args, source)
    if args.phantom is not None:
        return _with_covariates(args, source, write_netcdf, TISSUE_PARAMS)
    from fitting.transfer import load_new_calibration, load_population, transfer

    cal = load_new_calibration(args.new_calibration)
    pops = load_population(args.population) if args.population else None
    svi, nuts = _settings(args)
    site, site_from = _site_choice(args)
    model = transfer(source, cal, method=args.method, svi=svi, nuts=nuts, seed=args.seed,
                     population=pops, progress=None, name=args.name, site=site)
    write_netcdf(model, args.out)
    print(f"transferred {args.source} with {len(cal)} labelled sweeps ({args.method}) "
          f"-> {args.out}")
    _print_phi(model.meta["fit_info"]["transfer"], TISSUE_PARAMS, sweeps=True)
    _print_site(model, site_from)
    return 0


def _check_zero(args, source) -> None:
    """Refuse a campaign file whose longitudinal sweeps found their zero indentation
    elsewhere than the source model's were (``calibrate --longitudinal-zero``; a CSV does
    not say, and is taken as the source's): the transfer would take the protocol's
    difference for the tissue's, and palpate sweeps as the source model was calibrated."""
    from .fit import campaign_zero
    from .tables import model_zero

    if args.new_calibration is None:
        return
    new = campaign_zero(args.new_calibration, unknown=None)
    src = model_zero(args.source, source)
    if new is not None and new != src:
        raise ValueError(
            f"{args.new_calibration}: its longitudinal sweeps found their "
            f"zero at {new!r}, the source model {args.source} was calibrated with {src!r} "
            f"(calibrate the new sweeps with --longitudinal-zero {src}, or transfer from a "
            f"model of the zero {new!r})")


def _site_choice(args):
    """``--site-effect`` as ``transfer``'s ``site`` and where it comes from: "source" (the
    source model's own), None ("none"), or the ``models.SiteFit`` of a site-effect JSON
    file or of a model file that carries one (e.g. ``jaxpalp fit`` of a ``sites:S,R``
    campaign of the new tissue)."""
    import models

    choice = getattr(args, "site_effect", "source")
    if choice == "source":
        return "source", args.source
    if choice == "none":
        return None, "none"
    if str(choice).lower().endswith((".nc", ".nc4", ".h5")):
        fit = models.site_fit_of(models.read_netcdf(choice), choice)
        if fit is None:
            raise SystemExit(f"jaxpalp transfer: --site-effect {choice}: the model file has "
                             "no site effect (fit it on a sites:S,R campaign with jaxpalp fit)")
        return fit, choice
    return models.load_site_fit(choice), choice


def _print_site(model, site_from: str) -> None:
    """One line on the site effect the new model carries (``models.site``)."""
    from models.site import site_fit_of

    fit = site_fit_of(model)
    if fit is None:
        why = ("--site-effect none" if site_from == "none" else f"{site_from} has none")
        print(f"  site effect: none ({why}; palpate will take repeated longitudinal sweeps "
              "as independent)")
        return
    lines = sum(v.get("site_lines", 0) for v in model.meta["fit_info"]["transfer"].values())
    print(f"  site effect: carried from {site_from} ({fit.direction}; {lines} sweep line(s) "
          f"of the new calibration shared a site factor in the fit)")


def _settings(args):
    """The SVI and NUTS records of the options (``fitting.config``; validated there)."""
    from fitting.config import TRANSFER_NUTS, TRANSFER_SVI

    def given(**kw):
        return {k: v for k, v in kw.items() if v is not None}

    svi = TRANSFER_SVI.replace(**given(guide=getattr(args, "guide", None),
                                       max_steps=getattr(args, "max_steps", None)))
    nuts = TRANSFER_NUTS.replace(**given(num_warmup=getattr(args, "num_warmup", None),
                                         num_samples=getattr(args, "num_samples", None),
                                         num_chains=getattr(args, "num_chains", None)))
    return svi, nuts


def _print_phi(by_direction: dict, names, sweeps: bool) -> None:
    for d, info in by_direction.items():
        cells = ", ".join(
            f"{n} {m:+.3f}+-{s:.3f}"
            for n, m, s in zip(names, info["phi_mean"], info["phi_sd"], strict=True)
        )
        what = f" ({info['n_obs']} sweeps)" if sweeps else ""
        print(f"  {d}{what}: {cells}")


def _map_covariates(args):
    from fitting.transfer import covariates_from_map

    indent = {d: v for d, v in (("lateral", args.lateral_indentation_mm),
                                ("longitudinal", args.longitudinal_indentation_mm))
              if v is not None}
    return covariates_from_map(args.phantom, speed_mm_s=args.speed_mm_s,
                               indentation_mm=indent, shear_modulus_kpa=args.modulus_kpa)


def _active_plan(args) -> int:
    """``--plan N --plan-out PLAN.json``: the active few-shot plan as a calibration plan."""
    if args.phantom is None or args.new_calibration is not None or args.plan_out is None:
        raise SystemExit("jaxpalp transfer: --plan N expects COV.nc --phantom MAP.json "
                         "--plan-out PLAN.json and no NEW_CALIBRATION")
    if args.plan < 1:
        raise SystemExit(f"jaxpalp transfer: --plan: expected N >= 1 sweeps, got "
                         f"{args.plan}")
    from fitting.transfer import active_plan, covariate_model_of
    from jaxpalp.grid import PAPER_STIFFNESSES
    from jaxpalp.lab.calibration_design import condition_targets, plan_from_cells
    from jaxpalp.lab.phantom_map import load_map
    from models.fitted import read_netcdf

    from .tables import model_zero

    source = read_netcdf(args.source)
    cm = covariate_model_of(source, args.source)
    phantom = load_map(args.phantom)
    if args.stiffness is None:
        ks = PAPER_STIFFNESSES
    else:
        try:
            ks = [float(v) for v in args.stiffness.split(",") if v.strip()]
        except ValueError:
            raise SystemExit(f"jaxpalp transfer: --stiffness: expected comma-separated "
                             f"numbers, got {args.stiffness!r}") from None
    conds = tuple(condition_targets(phantom))
    plan = active_plan(cm, _map_covariates(args), args.plan, stiffnesses=ks,
                       conditions=conds, n_nodes=args.nodes_plan, seed=args.seed,
                       extrapolate=args.extrapolate,
                       tau_floor=getattr(args, "plan_tau_floor", PLAN_TAU_FLOOR))
    cal = plan_from_cells(phantom, plan.cells, design=f"active:{args.plan}", seed=args.seed,
                          speed_mm_per_s=30.0 if args.speed_mm_s is None else args.speed_mm_s,
                          indentation_mm={d: v for d, v in (
                              ("lateral", args.lateral_indentation_mm),
                              ("longitudinal", args.longitudinal_indentation_mm))
                              if v is not None})
    # the sweeps' zero is the model's: calibrate runs the plan with it, and the transfer
    # of its campaign refuses another
    cal = cal.with_zero(model_zero(args.source, source))
    cal.save(args.plan_out)
    print(f"active few-shot plan for {args.phantom} from {args.source}: {args.plan} sweeps "
          f"({plan.n_nodes} latent-effect nodes per direction, tau floor "
          f"{getattr(args, 'plan_tau_floor', PLAN_TAU_FLOOR):g}) -> {args.plan_out}")
    for j, ((d, c, k), g) in enumerate(zip(plan.cells, plan.gains, strict=True)):
        print(f"  {j + 1:3d}. {d:12s} {c:4s} K={k:<5g} +{g:.3f} nats")
    print("  expected information about the latent effect: " + ", ".join(
        f"{d} {v:.2f} nats" for d, v in plan.information.items())
          + ("" if plan.resolved_at is None else
             f" (the nodes are resolved after {plan.resolved_at} sweeps: the rest repeat)"))
    print(cal.describe())
    print(f"run it: jaxpalp calibrate --plan {args.plan_out} --phantom {args.phantom} --log "
          f"DIR --out NEW.nc; then jaxpalp transfer {args.source} NEW.nc --phantom "
          f"{args.phantom} --out MODEL.nc")
    return 0


def _with_covariates(args, source, write_netcdf, names) -> int:
    """The covariate model's zero-shot (no NEW_CALIBRATION) or few-shot transfer."""
    if args.population:
        raise SystemExit("jaxpalp transfer: --population and --phantom exclude each other "
                         "(the covariate model predicts the population prior)")
    from fitting.transfer import covariate_model_of, few_shot_transfer, zero_shot

    cm = covariate_model_of(source, args.source)
    covs = _map_covariates(args)
    for d, c in covs.items():
        if d in cm.fits:
            used = cm.fits[d].covariates.names
            print(f"  {d} covariates: " + ", ".join(
                f"{n} {'unknown (integrated over the library span)' if c[n] is None else c[n]}"
                for n in used))
    if args.new_calibration is None:
        model = zero_shot(cm, covs, n_nodes=args.nodes, seed=args.seed, name=args.name,
                          extrapolate=args.extrapolate)
        write_netcdf(model, args.out)
        print(f"zero-shot model of {args.phantom} from {args.source} ({args.nodes} "
              f"latent-effect nodes, no sweeps) -> {args.out}")
        _print_phi(model.meta["fit_info"]["zero_shot"]["by_direction"], names, sweeps=False)
        return 0
    from fitting.transfer import load_new_calibration

    cal = load_new_calibration(args.new_calibration)
    svi, nuts = _settings(args)
    site, site_from = _site_choice(args)
    model = few_shot_transfer(
        cm, covs, cal, extrapolate=args.extrapolate, method=args.method, svi=svi, nuts=nuts,
        seed=args.seed, progress=None, name=args.name, site=site)
    write_netcdf(model, args.out)
    print(f"transferred {args.source} to {args.phantom} with {len(cal)} labelled sweeps "
          f"and its covariates ({args.method}) -> {args.out}")
    _print_phi(model.meta["fit_info"]["transfer"], names, sweeps=True)
    _print_site(model, site_from)
    return 0


def add_arguments(p) -> None:
    """The ``transfer`` options."""
    p.description = __doc__.splitlines()[0]
    p.add_argument("source", metavar="SOURCE.nc",
                   help="the source tissue's fitted model, or a covariate model")
    p.add_argument("new_calibration", metavar="NEW_CALIBRATION", nargs="?", default=None,
                   help="labelled sweeps on the new tissue (.csv or campaign .nc); omitted "
                        "with --phantom: the zero-shot model")
    p.add_argument("--out", default=None, metavar="NEW.nc",
                   help="the new model's file (required unless --plan)")
    p.add_argument("--phantom", default=None, metavar="MAP.json",
                   help="the new phantom's map (jaxpalp.lab.phantom_map): its covariates for a "
                        "covariate model SOURCE.nc")
    p.add_argument("--speed-mm-s", type=float, default=None,
                   help="with --phantom: the sweep speed (default: the protocol's, 30)")
    p.add_argument("--lateral-indentation-mm", type=float, default=None,
                   help="with --phantom: the lateral indentation (default: the protocol's)")
    p.add_argument("--longitudinal-indentation-mm", type=float, default=None,
                   help="with --phantom: the longitudinal indentation (default: the "
                        "protocol's)")
    p.add_argument("--modulus-kpa", type=float, default=None,
                   help="with --phantom: the silicone's shear modulus where known (default: "
                        "the map's tissue.shear_modulus_kpa or simulation.shear_modulus_kpa, "
                        "else unknown)")
    p.add_argument("--extrapolate", action="store_true",
                   help="with --phantom: accept covariates far outside the library's span "
                        "(warns) instead of refusing them")
    p.add_argument("--nodes", type=int, default=32,
                   help="zero-shot: latent-effect nodes (draws of the new model)")
    p.add_argument("--plan", type=int, default=None, metavar="N",
                   help="with --phantom and a covariate model, no NEW_CALIBRATION: the "
                        "active few-shot plan of N sweeps (fitting.transfer.active_plan), "
                        "written to --plan-out as a calibration plan")
    p.add_argument("--plan-out", default=None, metavar="PLAN.json",
                   help="with --plan: the plan's file (jaxpalp calibrate --plan runs it)")
    p.add_argument("--nodes-plan", type=int, default=64, metavar="S",
                   help="with --plan: latent-effect nodes per direction")
    p.add_argument("--stiffness", default=None, metavar="K,K,...",
                   help="with --plan: candidate stiffness levels (Nm/rad; default the "
                        "paper's 15)")
    p.add_argument("--plan-tau-floor", type=float, default=PLAN_TAU_FLOOR, metavar="F",
                   help="with --plan: plan as if every latent sd were at least F x its unit "
                        f"(default {PLAN_TAU_FLOOR}: the robust plan, which beat the "
                        "stratified draws on 7 of 8 simulated targets at n = 25; 0: the "
                        "model's own spread)")
    p.add_argument("--method", choices=("svi", "nuts"), default="svi")
    p.add_argument("--guide", choices=("mvn", "normal"), default="mvn",
                   help="SVI guide: full-covariance (default) or mean-field normal")
    p.add_argument("--population", default=None, metavar="POP.json",
                   help="population prior of the tissue parameters by direction "
                        "(fitting.transfer.save_population; default: the one stored in "
                        "SOURCE.nc, else the hand-set default)")
    p.add_argument("--seed", type=int, default=0)
    # defaults: fitting.config.TRANSFER_SVI / TRANSFER_NUTS (None here: not given)
    p.add_argument("--max-steps", type=int, default=None,
                   help="SVI steps per direction (default 4000)")
    p.add_argument("--num-warmup", type=int, default=None,
                   help="NUTS warm-up draws (default 500)")
    p.add_argument("--num-samples", type=int, default=None,
                   help="NUTS draws per chain (default 500)")
    p.add_argument("--num-chains", type=int, default=None, help="NUTS chains (default 1)")
    p.add_argument("--site-effect", default="source", metavar="source|none|FILE",
                   help="the site effect the transfer integrates over the new sweeps' lines "
                        "and carries: the source model's (default), none, or a site-effect "
                        "JSON or model file of the new tissue's own (jaxpalp fit of a "
                        "sites:S,R campaign), where its lines vary less or more than the "
                        "source's")
    p.add_argument("--name", default="", help="name recorded in the model file")
