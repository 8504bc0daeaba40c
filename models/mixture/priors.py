r"""The prior of ``theta``: independent normals on the unit scale of the spec.

Stated once here and built by :func:`prior`, identical for the ``nn_`` blocks; the
"intercept" is a block's first column (the coefficient of P_0)::

    loc_coef, log_scale_coef:  Normal(0, 1); the intercepts Normal(0, 2) and Normal(-1, 1.5)
                               (a component is narrower than the spread over cells)
    loc_shift:                 "smooth": intercept Normal(0, 1.5) (in units of s_0), the
                               rest Normal(0, 0.5); "shared": Normal(0, 0.5)
    scale_gap_raw:             intercept Normal(0, 1.5) (a median scale ratio of
                               e^0.69 = 2), the rest Normal(0, 0.5)
    logit_coef:                Normal(0, 1); intercept Normal(-2, 1.5) (extra modes are
                               minor a priori, which shrinks towards fewer components)
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import numpyro
import numpyro.distributions as dist

from .packing import pack, site_shapes, unpack
from .spec import MixtureSpec


def prior(spec: MixtureSpec) -> tuple[np.ndarray, np.ndarray]:
    """Prior mean and sd of ``theta`` (independent normals; module docstring), each of
    shape (n_params,)."""
    loc, scale = {}, {}
    for name, shape in site_shapes(spec).items():
        m, sd = np.zeros(shape), np.ones(shape)
        base = name.removeprefix("nn_")
        if base == "loc_coef":
            sd[0] = 2.0
        elif base == "log_scale_coef":
            m[0], sd[0] = -1.0, 1.5
        elif base == "loc_shift" and m.ndim == 1:
            sd[:] = 0.5
        elif base == "loc_shift":
            sd[:, 0], sd[:, 1:] = 1.5, 0.5
        elif base == "scale_gap_raw" and m.ndim == 1:
            sd[:] = 1.5
        elif base == "scale_gap_raw":
            sd[:, 0], sd[:, 1:] = 1.5, 0.5
        elif base == "logit_coef":
            m[:, 0], sd[:, 0] = -2.0, 1.5
        loc[name], scale[name] = m, sd
    return pack(loc, spec), pack(scale, spec)


def sample_params(spec: MixtureSpec) -> dict:
    """Sample the parameter vector (one NumPyro site, ``theta``) and return its blocks.

    One vector site rather than one site per block: the autoguide and the ELBO then
    trace a handful of operations instead of ten sites' worth, which cuts XLA compile
    time several-fold for the same model.
    """
    m, sd = prior(spec)
    theta = numpyro.sample("theta", dist.Normal(jnp.asarray(m), jnp.asarray(sd)).to_event(1))
    return unpack(theta, spec)
