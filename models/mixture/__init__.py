r"""The parametric likelihood p_K(F | d) and p_K(F | no nodule) of one sweep direction.

The paper fits one kernel density per (stiffness, depth) and interpolates the densities
linearly in depth (Likelihood functions section, Fig. 13). Here each density is a finite
mixture of one component family (:mod:`jaxpalp.families`; default
:data:`DEFAULT_FAMILY`, the truncated normal) whose weights, locations and scales are
smooth functions of the depth d (mm) and the stiffness K (Nm/rad), fitted jointly on all
cells (SVI or NUTS, :mod:`fitting`), so that every d in the calibrated depth range and
every K in the probe's range has a density.

Parametrisation (C components; every density in the family's working variable y: y =
log F for the log-normal, y = F otherwise; ``center`` / ``spread`` are the mean and sd of
y over the calibration rows with a nodule, ``nn_center`` / ``nn_spread`` over those
without, fixed at fit time so that the priors are on a unit scale)::

    u = 2 (d - d_lo) / (d_hi - d_lo) - 1,   v = 2 (K - K_lo) / (K_hi - K_lo) - 1   in [-1, 1]
    B(d, K)  = P_i(u) P_j(v),  i <= depth_degree, j <= stiffness_degree   (Legendre, tensor)
    W(d, K)  = [P_0(u), ..., P_S(u), v],  S = shape_depth_degree           (shape basis)

    loc_0   = center + spread * B . loc_coef                 location of the main component
    log s_0 = log(spread) + B . log_scale_coef               scale of the main component
    logit_0 = 0,  logit_c = W . logit_coef[c-1]              mixture weights = softmax

and the extra components c = 1 .. C-1 (``component_form``), with g = ``scale_gap_floor``::

    "smooth" (default):  loc_c   = loc_0 + s_0 * (W . loc_shift[c-1])
                         log s_c = log s_{c-1} + g + softplus(W . scale_gap_raw[c-1])
    "shared" (older files; S = 1, W = [1, u, v]):
                         loc_c   = loc_0 + spread * loc_shift[c-1]
                         log s_c = log s_{c-1} + g + softplus(scale_gap_raw[c-1])

The no-nodule density has the same structure with its own blocks (prefixed ``nn_``,
scaled by ``nn_center`` / ``nn_spread``) on bases in K only (P_j(v) and [1, v]). The
scales are ordered (component 0 the sharpest, each next one at least e^g wider), which
fixes the labels. All blocks form one vector ``theta`` (:func:`pack` / :func:`unpack`)
with independent normal priors (:mod:`models.mixture.priors`). The fit reads F = 0 N as
"F within the zero bin [0, ``zero_bin_n``]" (:class:`ZeroBinned`).
:func:`mixture_params` is a pure function of a parameter dict, so a tissue-level model
(:mod:`models.hierarchical`) can move ``theta`` and call it.

Why these choices, and what they measured: ``docs/models.md``.

Modules: :mod:`~models.mixture.spec`, :mod:`~models.mixture.bases`,
:mod:`~models.mixture.packing`, :mod:`~models.mixture.priors`,
:mod:`~models.mixture.params`, :mod:`~models.mixture.distributions`,
:mod:`~models.mixture.model`.
"""

from __future__ import annotations

from jaxpalp.families import FAMILIES

from .bases import Design, design
from .distributions import (
    SUPPORT_CONSTRAINTS,
    Component,
    TruncatedNormalMixture,
    ZeroBinned,
    calibration_distribution,
    component_distribution,
    family_mixture,
    log_mass_below,
    mixture_distribution,
    zero_bin_log_density,
)
from .model import batched_log_prob, likelihood_model, log_prob
from .packing import n_params, pack, site_shapes, unpack
from .params import mixture_params, row_params
from .priors import prior, sample_params
from .spec import (
    COMPONENT_FORMS,
    DEFAULT_FAMILY,
    SCALE_GAP_FLOOR,
    ZERO_BIN_FRACTION,
    MixtureSpec,
    spec_for_data,
    working_variable,
)

__all__ = [
    "COMPONENT_FORMS",
    "DEFAULT_FAMILY",
    "FAMILIES",
    "SCALE_GAP_FLOOR",
    "SUPPORT_CONSTRAINTS",
    "ZERO_BIN_FRACTION",
    "Component",
    "Design",
    "MixtureSpec",
    "TruncatedNormalMixture",
    "ZeroBinned",
    "batched_log_prob",
    "calibration_distribution",
    "component_distribution",
    "design",
    "family_mixture",
    "likelihood_model",
    "log_mass_below",
    "log_prob",
    "mixture_distribution",
    "mixture_params",
    "n_params",
    "pack",
    "prior",
    "row_params",
    "sample_params",
    "site_shapes",
    "spec_for_data",
    "unpack",
    "working_variable",
    "zero_bin_log_density",
]

# private names of the old single module, which callers (tests, models.table) import
from .bases import _jnp_design as _jnp_design  # noqa: E402
from .bases import _scaled as _scaled  # noqa: E402
from .model import _batched_log_prob as _batched_log_prob  # noqa: E402
from .model import _log_prob as _log_prob  # noqa: E402
from .params import _head_params as _head_params  # noqa: E402
