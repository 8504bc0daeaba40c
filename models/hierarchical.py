r"""A hierarchical likelihood over tissues: a shared shape over (depth, stiffness) and a few
tissue-level parameters, with a population prior (the paper's Discussion: "mixture models
whose parameters are re-learnt for a new material").

The single-tissue mixture of :mod:`models.mixture` describes one direction's
p_K(F | d) and p_K(F | no nodule) by a coefficient vector ``theta`` on Legendre bases
B(d, K) = P_i(u) P_j(v). Here ``theta`` is the *shape shared across tissues*, and a tissue
t moves it by a vector ``phi_t`` of :data:`TISSUE_PARAMS` (all in the unit scale of the
spec: working variable y = log F for the log-normal family, F otherwise, divided by the
spec's ``spread`` / ``nn_spread``)::

    loc_coef[0]        += offset             prominence scale / offset of the nodule rows
    loc_coef[i >= 1]   *= exp(log_gain)      contrast over depth (e.g. nodule size)
    loc_coef[(0, 1)]   += stiffness_slope    stiffness response (coefficient of P_1(v))
    log_scale_coef[0]  += log_noise          noise scale of every component
    nn_loc_coef[0]     += nn_offset          the same for the no-nodule density
    nn_loc_coef[1]     += nn_stiffness_slope
    nn_log_scale_coef[0] += nn_log_noise

P_0 = 1 and P_1(v) = v, so each move is exact in the single-tissue parametrisation:
:func:`apply_tissue` maps (theta, phi) to another ``theta``, and a transferred model is an
ordinary :class:`~models.fitted.FittedModel` (same spec, draws of the moved ``theta``)
that ``to_table`` / ``predictive_table`` / netCDF handle unchanged. phi = 0 is the source
tissue itself.

The generative model (:func:`hierarchical_model`; T tissues, rows tagged by tissue)::

    theta = shape_loc + shape_scale e,  e ~ Normal(0, 1)      shared shape: the source
                                                              posterior as its prior
    mu    = pop_loc + pop_scale m,      m ~ Normal(0, 1)      (learn_population only)
    tau   = pop_scale h,                h ~ HalfNormal(1)     (learn_population only)
    phi_t = mu + tau z_t,               z_t ~ Normal(0, 1)    tissue t (or Student-t(df):
                                                              a population with heavier
                                                              tails, PopulationPrior.df)
    F_r   ~ p(F | d_r, K_r; apply_tissue(theta, phi_{t_r}))

Every latent is non-centred (unit scale whatever the source's posterior width), so one
data-independent initialisation (all zeros, h = 1) serves every fit, and NUTS sees an
isotropic geometry.

With ``learn_population=False``, (mu, tau) are fixed at a :class:`PopulationPrior`
(learnt earlier from source tissues) and the model is the few-shot transfer to one new
tissue. The default population prior (:func:`default_population`, used when only one
source tissue is known, from which no between-tissue spread can be learnt) is zero-mean
with the scales :data:`DEFAULT_POPULATION_SCALE`, an assumption stated here: about
a factor e^(1 spread) in prominence scale, 30 % in depth contrast, half a spread of
stiffness slope and a factor e^0.5 in noise.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
import numpyro
import numpyro.distributions as dist
from jaxtyping import Array, Float, Int

from .mixture import Design, MixtureSpec, family_mixture, mixture_params, pack, unpack
from .site import grouped_log_lik

#: Names of the tissue-level parameters phi, in order (module docstring).
TISSUE_PARAMS = (
    "offset",
    "log_gain",
    "stiffness_slope",
    "log_noise",
    "nn_offset",
    "nn_stiffness_slope",
    "nn_log_noise",
)
N_TISSUE = len(TISSUE_PARAMS)
#: Prior sd of each tissue-level parameter when no population has been learnt.
DEFAULT_POPULATION_SCALE = (1.0, 0.3, 0.5, 0.5, 1.0, 0.5, 0.5)


@dataclass(frozen=True)
class PopulationPrior:
    """The distribution of a new tissue's parameters phi: independent normals.

    Args:
        loc: mean of phi, shape (:data:`N_TISSUE`,), order :data:`TISSUE_PARAMS`.
        scale: sd of phi (> 0), same shape.
        n_tissues: how many source tissues it was learnt from (1: the default prior).
        df: degrees of freedom of a Student-t population (heavier tails than the normal,
            for a spread estimated from few tissues: a new tissue far from them is not
            pinned to them), or None for the normal.
    """

    loc: tuple[float, ...]
    scale: tuple[float, ...]
    n_tissues: int = 1
    df: float | None = None

    def __post_init__(self):
        loc = np.asarray(self.loc, np.float64)
        scale = np.asarray(self.scale, np.float64)
        for name, a in (("loc", loc), ("scale", scale)):
            if a.shape != (N_TISSUE,) or not np.all(np.isfinite(a)):
                raise ValueError(
                    f"population.{name}: expected {N_TISSUE} finite values "
                    f"({', '.join(TISSUE_PARAMS)}), got {a.tolist()}"
                )
        if np.any(scale <= 0):
            raise ValueError(f"population.scale: expected values > 0, got {scale.tolist()}")
        if int(self.n_tissues) < 1:
            raise ValueError(f"population.n_tissues: expected >= 1, got {self.n_tissues}")
        object.__setattr__(self, "loc", tuple(float(v) for v in loc))
        object.__setattr__(self, "scale", tuple(float(v) for v in scale))
        object.__setattr__(self, "n_tissues", int(self.n_tissues))
        if self.df is not None:
            if not (np.isfinite(self.df) and float(self.df) > 0):
                raise ValueError(f"population.df: expected a value > 0 or None, got {self.df}")
            object.__setattr__(self, "df", float(self.df))

    def to_dict(self) -> dict:
        """JSON-ready form (stored in a model's ``meta["fit_info"]["population"]``)."""
        return {"names": list(TISSUE_PARAMS), "loc": list(self.loc),
                "scale": list(self.scale), "n_tissues": self.n_tissues, "df": self.df}

    @classmethod
    def from_dict(cls, d: dict) -> PopulationPrior:
        """Inverse of :meth:`to_dict` (``ValueError`` naming a missing or wrong field)."""
        try:
            names = tuple(d["names"])
            loc, scale = tuple(d["loc"]), tuple(d["scale"])
            if names != TISSUE_PARAMS:
                raise ValueError(
                    f"population.names: expected {list(TISSUE_PARAMS)}, got {list(names)}"
                )
            return cls(loc, scale, int(d.get("n_tissues", 1)), d.get("df"))
        except KeyError as e:
            raise ValueError(f"population: missing field {e}") from e


def default_population() -> PopulationPrior:
    """Zero-mean population prior with :data:`DEFAULT_POPULATION_SCALE` (one source)."""
    return PopulationPrior((0.0,) * N_TISSUE, DEFAULT_POPULATION_SCALE, 1)


def check_spec(spec: MixtureSpec) -> None:
    """The tissue moves need a stiffness slope: ``ValueError`` if the spec has none."""
    if spec.stiffness_degree < 1:
        raise ValueError(
            "spec.stiffness_degree: expected >= 1 (the tissue-level stiffness response is "
            f"the coefficient of P_1(v)), got {spec.stiffness_degree}"
        )


def apply_tissue(named: dict, phi: Float[Array, "... 7"], spec: MixtureSpec) -> dict:
    """Move a shape ``theta`` (named blocks) by tissue parameters ``phi`` (exact, linear in
    the intercepts, multiplicative in the depth contrast; module docstring).

    Args:
        named: blocks of :func:`models.mixture.unpack`, leading batch dims allowed.
        phi: tissue parameters, shape (..., :data:`N_TISSUE`), broadcast against the
            blocks' batch dims.
        spec: the mixture's spec (degrees).

    Returns:
        The moved blocks (same keys and shapes; jnp arrays).
    """
    check_spec(spec)
    nk = spec.stiffness_degree + 1
    phi = jnp.asarray(phi)
    out = {k: jnp.asarray(v) for k, v in named.items()}
    off, lg, slope, lnoise, nn_off, nn_slope, nn_lnoise = (phi[..., i] for i in range(N_TISSUE))
    loc = out["loc_coef"]
    gain = jnp.where(jnp.arange(loc.shape[-1]) >= nk, jnp.exp(lg)[..., None], 1.0)
    loc = loc * gain
    loc = loc.at[..., 0].add(off).at[..., 1].add(slope)
    out["loc_coef"] = loc
    out["log_scale_coef"] = out["log_scale_coef"].at[..., 0].add(lnoise)
    out["nn_loc_coef"] = out["nn_loc_coef"].at[..., 0].add(nn_off).at[..., 1].add(nn_slope)
    out["nn_log_scale_coef"] = out["nn_log_scale_coef"].at[..., 0].add(nn_lnoise)
    return out


def apply_tissue_theta(theta: Float[Array, "... n_params"], phi, spec: MixtureSpec):
    """:func:`apply_tissue` on the packed vector ``theta`` (returns a packed vector)."""
    return pack(apply_tissue(unpack(jnp.asarray(theta), spec), phi, spec), spec)


def tissue_distribution(
    theta: Float[Array, " n_params"],
    phi: Float[Array, "T 7"],
    tissue: Int[Array, " n"],
    x: Design,
    spec: MixtureSpec,
) -> dist.Distribution:
    """p(F | d, K, tissue) at every design row, batch shape (n,).

    The mixture parameters are computed once per tissue (T is small) and each row picks
    its tissue's: no Python control flow, so it traces once for any number of rows.
    The mixture is ``models.mixture.family_mixture`` of the spec's family.
    """
    per = jax.vmap(lambda p: mixture_params(
        unpack(apply_tissue_theta(theta, p, spec), spec), x, spec))(phi)
    # mixture_params is per design point, or per distinct cell with ``x.cell`` mapping
    # rows to cells (both layouts of models.mixture.Design are accepted)
    cell = getattr(x, "cell", None)
    rows = jnp.arange(tissue.shape[0]) if cell is None else jnp.asarray(cell)
    logits, loc, scale = (a[tissue, rows] for a in per)
    return family_mixture(spec.family, logits, loc, scale)


def hierarchical_model(
    x: Design,
    tissue: Int[Array, " n"],
    weight: Float[Array, " n"],
    prominence_n: Float[Array, " n"] | None = None,
    *,
    spec: MixtureSpec,
    n_tissues: int,
    shape_loc: Float[Array, " n_params"],
    shape_scale: Float[Array, " n_params"],
    pop_loc: Float[Array, " 7"],
    pop_scale: Float[Array, " 7"],
    learn_population: bool = False,
    pop_df: float | None = None,
    site_group: Int[Array, " n"] | None = None,
    site_sigma: Float[Array, " n"] | None = None,
) -> None:
    """The NumPyro model of the module docstring (one direction).

    Args:
        x: design of the rows (all tissues), see :func:`models.mixture.design`; built
            with the *source* spec so that every tissue shares its scaling.
        tissue: tissue index of each row in [0, n_tissues), shape (n,).
        weight: 1 for a real row, 0 for padding (rows are padded to a few fixed sizes so
            that one compiled program serves many calibration sizes), shape (n,).
        prominence_n: observed F (N), shape (n,), or None for the prior predictive.
        spec: the source's mixture spec (static).
        n_tissues: number of tissues T (static).
        shape_loc, shape_scale: prior of the shared shape ``theta`` (source posterior).
        pop_loc, pop_scale: the population prior (fixed), or the centre and scale of the
            hyperpriors on (mu, tau) when ``learn_population``.
        learn_population: sample the population mean mu and sd tau (several tissues).
        pop_df: z_t ~ Student-t(pop_df) instead of Normal(0, 1) (static; a population
            with heavier tails, :class:`PopulationPrior`'s ``df``).
        site_group, site_sigma: the rows' sweep lines and the sd of each row's log site
            factor (:func:`models.site.grouped_log_lik`: the rows of one line share a
            factor, integrated out); None: every row independent.
    """
    n_theta = shape_loc.shape[-1]
    e = numpyro.sample("shape_z", dist.Normal(0.0, 1.0).expand([n_theta]).to_event(1))
    theta = numpyro.deterministic("theta", shape_loc + shape_scale * e)
    if learn_population:
        m = numpyro.sample("pop_z", dist.Normal(0.0, 1.0).expand([N_TISSUE]).to_event(1))
        h = numpyro.sample("pop_h", dist.HalfNormal(1.0).expand([N_TISSUE]).to_event(1))
        mu = numpyro.deterministic("pop_loc", pop_loc + pop_scale * m)
        tau = numpyro.deterministic("pop_scale", pop_scale * h)
    else:
        mu, tau = jnp.asarray(pop_loc), jnp.asarray(pop_scale)
    with numpyro.plate("tissue", n_tissues):
        base = (dist.Normal(0.0, 1.0) if pop_df is None else
                dist.StudentT(float(pop_df), 0.0, 1.0))
        z = numpyro.sample("z", base.expand([N_TISSUE]).to_event(1))
    phi = numpyro.deterministic("phi", mu + tau * z)
    mix = tissue_distribution(theta, phi, tissue, x, spec)
    if prominence_n is None:
        with numpyro.plate("obs", tissue.shape[0]):
            numpyro.sample("F", mix)
        return
    # masked likelihood: padding rows carry weight 0 (F there is any value in the support)
    if site_group is None:
        numpyro.factor("F", jnp.sum(weight * mix.log_prob(prominence_n)))
    else:
        numpyro.factor("F", grouped_log_lik(mix, prominence_n, weight, site_group,
                                            site_sigma))
