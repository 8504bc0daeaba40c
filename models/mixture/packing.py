"""The parameter vector ``theta``: the names, shapes and order of its blocks."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from .spec import MixtureSpec


def site_shapes(spec: MixtureSpec) -> dict[str, tuple[int, ...]]:
    """Name and shape of every named block of the parameter vector ``theta``, in order."""
    extra = spec.n_components - 1
    nk = spec.stiffness_degree + 1
    shapes = {
        "loc_coef": (spec.n_basis,), "log_scale_coef": (spec.n_basis,),
        "nn_loc_coef": (nk,), "nn_log_scale_coef": (nk,),
    }
    nw = spec.shape_depth_degree + 2
    if extra and spec.component_form == "shared":
        shapes |= {
            "loc_shift": (extra,), "scale_gap_raw": (extra,), "logit_coef": (extra, nw),
            "nn_loc_shift": (extra,), "nn_scale_gap_raw": (extra,),
            "nn_logit_coef": (extra, 2),
        }
    elif extra:
        shapes |= {
            "loc_shift": (extra, nw), "scale_gap_raw": (extra, nw), "logit_coef": (extra, nw),
            "nn_loc_shift": (extra, 2), "nn_scale_gap_raw": (extra, 2),
            "nn_logit_coef": (extra, 2),
        }
    return shapes


def n_params(spec: MixtureSpec) -> int:
    """Length of the parameter vector ``theta``."""
    return int(sum(np.prod(s) for s in site_shapes(spec).values()))


def pack(named: dict, spec: MixtureSpec):
    """Named blocks (leading batch dims allowed) -> ``theta`` of shape (..., n_params)."""
    shapes = site_shapes(spec)
    parts = []
    for name, shape in shapes.items():
        a = jnp.asarray(named[name]) if not isinstance(named[name], np.ndarray) else named[name]
        batch = a.shape[: a.ndim - len(shape)]
        parts.append(a.reshape((*batch, -1)))
    xp = np if all(isinstance(p, np.ndarray) for p in parts) else jnp
    return xp.concatenate(parts, axis=-1)


def unpack(theta, spec: MixtureSpec) -> dict:
    """``theta`` of shape (..., n_params) -> named blocks of shape (..., *block_shape)."""
    out, i = {}, 0
    batch = theta.shape[:-1]
    for name, shape in site_shapes(spec).items():
        n = int(np.prod(shape))
        out[name] = theta[..., i : i + n].reshape((*batch, *shape))
        i += n
    return out
