"""The transfer evaluation's configuration: the source phantom's and the targets' simulated
phantoms, the library of source phantoms a population prior is learnt from, the sizes of
the full and the reduced runs (:mod:`eval_transfer` runs them)."""

from __future__ import annotations

from pathlib import Path

HERE = Path(__file__).resolve().parent

RESULTS = HERE / "results"

ECOFLEX_MU_KPA = 12.6

#: name -> (phantom_overrides, protocol_overrides, description)
TARGETS = {
    "softer30": ({"shear_modulus_kpa": 0.7 * ECOFLEX_MU_KPA}, {}, "silicone 30 % softer"),
    "stiffer30": ({"shear_modulus_kpa": 1.3 * ECOFLEX_MU_KPA}, {}, "silicone 30 % stiffer"),
    # thicker, not thinner: a 20 mm layer cannot hold a 16 mm nodule 6 or 8 mm deep (the
    # simulator refuses depth > thickness - diameter = 4 mm)
    "thick30": ({"thickness_mm": 30.0}, {}, "30 mm thick"),
    "nodule10": ({"nodule_diameter_mm": 10.0}, {}, "10 mm nodules"),
    "speed20": ({}, {"speed_mm_s": 20.0}, "20 mm/s sweeps"),
}

#: Source phantoms the population prior is learnt from (with the source itself), as a lab
#: would keep a small library of calibrated phantoms: one step along each axis the targets
#: vary on (shear modulus, thickness, nodule size, sweep speed), about halfway between the
#: source and a target and never a target's own value, so that the population's spread
#: says how far the tissue parameters move per change of that size, not where a target is.
SOURCES = {
    "softer15": ({"shear_modulus_kpa": 0.85 * ECOFLEX_MU_KPA}, {}, "silicone 15 % softer"),
    "stiffer15": ({"shear_modulus_kpa": 1.15 * ECOFLEX_MU_KPA}, {}, "silicone 15 % stiffer"),
    "thick27": ({"thickness_mm": 27.5}, {}, "27.5 mm thick"),
    "nodule13": ({"nodule_diameter_mm": 13.0}, {}, "13 mm nodules"),
    "speed25": ({}, {"speed_mm_s": 25.0}, "25 mm/s sweeps"),
}

#: Targets whose covariates lie outside the covariate library's span
#: (``fitting.transfer.library.LIBRARY_SPAN``), to show what extrapolation costs.
OUTSIDE = {
    "stiffer60": ({"shear_modulus_kpa": 1.6 * ECOFLEX_MU_KPA}, {},
                  "silicone 60 % stiffer (outside the library)"),
    "speed40": ({}, {"speed_mm_s": 40.0}, "40 mm/s sweeps (outside the library)"),
}

#: A target with weak nodules at the corner of the library's design span (its smallest
#: nodules in its thickest layer; just outside the range a 16-phantom hypercube draws):
#: where the lateral sweep at K_detect separates nodule from none worst.
WEAK = {
    "weak9": ({"nodule_diameter_mm": 9.0, "thickness_mm": 32.0}, {},
              "9 mm nodules, 32 mm thick (weak nodules)"),
}

SIZES = {
    False: {"n_trials": 6, "source_trials": 10, "stiffness_stride": 1, "n_episodes": 200,
            "n_repeats": 6, "shots": (5, 10, 25, 50), "lateral_share": 0.5, "n_draws": 32,
            "targets": tuple(TARGETS), "sources": tuple(SOURCES)},
    True: {"n_trials": 3, "source_trials": 4, "stiffness_stride": 3, "n_episodes": 40,
           "n_repeats": 2, "shots": (5, 25), "lateral_share": 0.5, "n_draws": 32,
           "targets": ("softer30", "nodule10"), "sources": ("softer15", "nodule13")},
}

#: Population priors :func:`run` can use: learnt from :data:`SOURCES` and the source
#: phantom by ``fitting.transfer.learn_population`` (the joint hierarchical fit by SVI,
#: "learnt", or per-tissue transfers summarised by moments), or ``default_population()``.
POPULATIONS = ("learnt", "moments", "default")

#: The shared shape the transfer keeps: the source phantom's model, or a model fitted on
#: the pool of the source and the :data:`SOURCES` phantoms (their nodule sites and
#: surfaces averaged: one campaign's per-nodule biases are not carried to every target).
SHAPES = ("source", "pooled")

#: Sizes of the covariate evaluation: the library (phantoms drawn by a Latin hypercube over
#: ``fitting.transfer.LIBRARY_SPAN``, few trials each: the pool is what informs the
#: covariates' effect), the targets' campaigns, the few-shot draws.
COV_SIZES = {
    False: {"library": 16, "library_trials": 2, "library_stride": 2, "source_trials": 6,
            "source_stride": 1, "degree": 1, "n_trials": 6, "stiffness_stride": 1,
            "n_episodes": 200, "n_repeats": 4, "shots": (25,), "lateral_share": 0.5,
            "n_draws": 32, "nodes": 32, "targets": (*TARGETS, *OUTSIDE, *WEAK)},
    True: {"library": 6, "library_trials": 1, "library_stride": 3, "source_trials": 2,
           "source_stride": 3, "degree": 1, "n_trials": 3, "stiffness_stride": 3,
           "n_episodes": 40, "n_repeats": 1, "shots": (25,), "lateral_share": 0.5,
           "n_draws": 32, "nodes": 32, "targets": ("softer30", "stiffer60")},
}
