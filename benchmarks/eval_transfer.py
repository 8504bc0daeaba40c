"""Few-shot transfer of the likelihoods to new simulated phantoms: the evaluation's command line.

For a source phantom (the paper's Ecoflex 00-10, 25 mm, 16 mm nodules, 30 mm/s) and
target phantoms that differ from it, all simulated by ``jaxpalp.sim.campaign``:

(a) the source model as it is (fitted on a campaign of the source phantom), (b)
``fitting.transfer.transfer`` from n = 5, 10, 25, 50 labelled sweeps of the target
(``few_shot``: directions alternate, conditions cycle in a random order, stiffness levels
stratified over the range, trial uniform), (c) a full refit (``fitting.svi.fit_svi``) on
a whole campaign of the target. Each model then palpates the target in closed loop
(``closed_loop``: Algorithm 1 with the predictive tables, sensing by resampling simulated
prominences of a *held-out* campaign).

What the transfer starts from, as a lab with a small library of calibrated phantoms
would: the source phantom and the :data:`SOURCES` phantoms (one campaign each, one step
along each axis the targets vary on, never a target's value). By default the shared
shape is a model fitted on their pooled rows (``--shape pooled``; one campaign's
per-nodule biases are averaged out, and its closed loop as it is is reported as "pooled
library") and the population prior of the tissue parameters is learnt from them by
``fitting.transfer.learn_population`` (``--population learnt``: the joint hierarchical
fit by SVI; ``moments``; ``default``: the hand-set prior). The same shape and
population serve every target; nothing of a target is used before its few sweeps.

Noise of the ratio (the figure of merit is a ratio of two noisy RMSEs):

- held out = another phantom of the target material: each target is simulated with two
  keys (other surface, other nodule sites). Within one campaign every trial of a
  condition sits over the same nodule and patch of surface, which biases that condition's
  prominences by as much as the material changes them (d4 - d6 gap 0.016 to 0.074 N
  longitudinally across campaigns); a parity split of one campaign lets a full refit
  learn those per-nodule biases and scores it on the same nodules. Two folds (fit on
  campaign f, palpate campaign 1 - f) average the two phantoms;
- common random numbers: in a fold, every model runs on the same episode key;
- ``n_repeats`` few-shot draws per fold and n (their sd is reported, and a bootstrap
  interval of the n = 25 ratio over them);
- ``n_episodes`` episodes per condition (200: sd over episode keys ~0.01 mm).

Writes benchmarks/results/transfer.md (and .json) and prints the table. The bar: from 25
sweeps, depth RMSE within 20 % of the full refit's.

The experiments live beside this script: ``transfer_config`` (phantoms, sizes),
``transfer_cache`` (the simulated campaigns), ``transfer_runs`` (:func:`run`, the fold
set-up), ``transfer_covariate`` (the covariate model, the active few-shot plan) and
``transfer_tables`` (the results' Markdown and JSON).

    .venv/bin/python benchmarks/eval_transfer.py            # full (see SIZES)
    .venv/bin/python benchmarks/eval_transfer.py --reduced  # quick check
    .venv/bin/python benchmarks/eval_transfer.py --shape source --population default
                                                            # the source model, the hand-set prior
    .venv/bin/python benchmarks/eval_transfer.py --targets thick30 stiffer30 --repeats 3
    .venv/bin/python benchmarks/eval_transfer.py --covariate --cache DIR
                              # zero-shot / few-shot with the covariate model
                              # (run_covariate; results/transfer_covariate.md)

Prominences: ``jaxpalp.signal.process`` when this tree has it (the one pipeline);
otherwise :func:`reference_features`, the paper's recipe with scipy and pybaselines
(Savitzky-Golay 501 / 3 at 10 kHz, AsLS baseline at 1 kHz over the sweeping period, the
prominence at the filtered force's maximum). The table says which was used.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the experiments beside it
from transfer_config import OUTSIDE, POPULATIONS, SHAPES, TARGETS, WEAK
from transfer_covariate import run_active, run_covariate
from transfer_runs import run


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reduced", action="store_true", help="small campaigns, two targets")
    ap.add_argument("--cache", default=None, help="campaign cache folder")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeats", type=int, default=None,
                    help="few-shot draws per fold and n (default: SIZES; fewer is faster "
                         "and noisier)")
    ap.add_argument("--population", choices=POPULATIONS, default="learnt",
                    help="population prior of the tissue parameters: learnt from the "
                         "source phantoms (SOURCES, the default) or the hand-set default")
    ap.add_argument("--df", default=None,
                    help="Student-t tails of the learnt population: a number or 'auto' "
                         "(sources - 1); default normal")
    ap.add_argument("--shape", choices=SHAPES, default="pooled",
                    help="shared shape of the transfer: the source model or a fit on the "
                         "pooled source phantoms")
    ap.add_argument("--targets", nargs="+", default=None, choices=(*TARGETS, *OUTSIDE, *WEAK),
                    help="only these targets (results written with their names appended; "
                         "the OUTSIDE ones with --covariate only)")
    ap.add_argument("--covariate", action="store_true",
                    help="zero-shot and few-shot with the covariate model "
                         "(writes results/transfer_covariate*.md)")
    ap.add_argument("--method", choices=("svi", "nuts"), default="svi",
                    help="with --covariate: how the covariate model is fitted")
    ap.add_argument("--library", type=int, default=None,
                    help="with --covariate: library phantoms (default: COV_SIZES)")
    ap.add_argument("--few-shot-plan", choices=("stratified", "active"), default="stratified",
                    help="with --covariate: 'active' compares the active few-shot plan with "
                         "the stratified draws (writes results/transfer_active*.md)")
    ap.add_argument("--shots", type=int, nargs="+", default=None,
                    help="with --few-shot-plan active: the n to compare (default 25)")
    ap.add_argument("--episodes", type=int, default=None,
                    help="with --few-shot-plan active: episodes per condition (default: "
                         "COV_SIZES)")
    ap.add_argument("--covariate-model", default=None, metavar="COV.nc",
                    help="with --few-shot-plan active: this covariate model instead of the "
                         "library fit")
    ap.add_argument("--plan-tau-floor", type=float, default=None, metavar="F",
                    help="with --few-shot-plan active: also the robust plan, planned as if "
                         "every latent sd were at least F x its unit")
    a = ap.parse_args(argv)
    if a.covariate and a.few_shot_plan == "active":
        run_active(a.reduced, cache=a.cache, seed=a.seed,
                   log=lambda m: print(m, file=sys.stderr), repeats=a.repeats,
                   targets=a.targets, method=a.method, library=a.library, shots=a.shots,
                   episodes=a.episodes, model_path=a.covariate_model,
                   tau_floor=a.plan_tau_floor)
        return 0
    if a.covariate:
        run_covariate(a.reduced, cache=a.cache, seed=a.seed,
                      log=lambda m: print(m, file=sys.stderr), repeats=a.repeats,
                      targets=a.targets, method=a.method, library=a.library)
        return 0
    run(a.reduced, cache=a.cache, seed=a.seed, log=lambda m: print(m, file=sys.stderr),
        repeats=a.repeats, population=a.population, targets=a.targets,
        df=a.df if a.df in (None, "auto") else float(a.df), shape=a.shape)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
