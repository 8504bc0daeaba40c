"""A fitted likelihood model (both directions) and its netCDF file format.

A :class:`FittedModel` holds, per direction, the :class:`~models.mixture.MixtureSpec`
and posterior draws of every latent site (dims ``chain, draw, ...``; SVI fits store draws
from the guide with one chain). The file format lives here, not in ``fitting``, so that
:func:`models.load_default` can read the shipped model without importing ``fitting``;
``fitting.save`` / ``fitting.load`` are the user-facing entry points.

File layout (netCDF4 / HDF5 via h5netcdf, an ``xarray.DataTree``; never pickle)::

    /                 attrs: schema = "jaxpalp.likelihood_model", schema_version = 1,
                             method ("svi" | "nuts" | ...), name, synthetic (0/1),
                             description, source, tissue, exclusions (JSON list),
                             fit_info (JSON: steps, losses, divergences, ... per direction;
                             "site_effect": the model's site effect, schema
                             jaxpalp.site_effect, models.site.site_fit_of),
                             grid_k_detect_nm_per_rad, grid_stiffness_range_nm_per_rad
                      coords: grid_depth_mm (n_depth), grid_stiffness_nm_per_rad (n_k): the
                             Grid the model is meant for (``FittedModel.grid``)
    /lateral          data vars: one per latent site, dims (chain, draw, <site dims>);
    /longitudinal     n_obs (condition, stiffness): calibration rows per cell
                      attrs: the MixtureSpec fields (family, n_components, degrees,
                             ranges, center, spread)
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import xarray as xr

from jaxpalp.grid import DIRECTIONS, Grid
from jaxpalp.jsonio import loads

from .mixture import MixtureSpec, batched_log_prob, log_prob, site_shapes

SCHEMA = "jaxpalp.likelihood_model"
SCHEMA_VERSION = 1


@dataclass(frozen=True)
class DirectionFit:
    """One direction's fitted mixture.

    Args:
        spec: the mixture's static description.
        draws: block name (``models.mixture.site_shapes``) -> posterior draws of that block
            of ``theta``, shape (n_chain, n_draw, *block_shape).
        n_obs: calibration rows per cell as a DataArray (condition, stiffness), or None.
    """

    spec: MixtureSpec
    draws: dict[str, np.ndarray]
    n_obs: xr.DataArray | None = None

    def __post_init__(self):
        want = site_shapes(self.spec)
        if set(want) != set(self.draws):
            raise ValueError(
                f"draws: expected the sites {sorted(want)}, got {sorted(self.draws)}"
            )
        for name, shape in want.items():
            a = np.asarray(self.draws[name])
            if a.ndim != 2 + len(shape) or a.shape[2:] != shape:
                raise ValueError(
                    f"draws[{name!r}]: expected shape (chain, draw, *{shape}), got {a.shape}"
                )
            if not np.all(np.isfinite(a)):
                raise ValueError(f"draws[{name!r}]: expected finite values, found NaN/inf")

    @property
    def n_draws(self) -> int:
        a = next(iter(self.draws.values()))
        return a.shape[0] * a.shape[1]

    def flat_draws(self) -> dict[str, np.ndarray]:
        """Draws with chain and draw merged: site -> (n_chain * n_draw, *site_shape)."""
        return {k: v.reshape((-1, *v.shape[2:])) for k, v in self.draws.items()}

    def point(self) -> dict[str, np.ndarray]:
        """Posterior mean of every site (the coefficients enter the linear predictors of
        location, log-scale and logits linearly, so this is the plug-in at the posterior
        mean of those predictors)."""
        return {k: v.mean(axis=(0, 1)) for k, v in self.draws.items()}

    def thinned(self, n: int) -> dict[str, np.ndarray]:
        """``n`` draws evenly spaced over all chains: site -> (n, *site_shape)."""
        flat = self.flat_draws()
        total = self.n_draws
        idx = np.linspace(0, total - 1, min(n, total)).round().astype(int)
        return {k: v[idx] for k, v in flat.items()}


@dataclass(frozen=True)
class FittedModel:
    """Likelihood models of both directions, fitted on one calibration.

    Args:
        fits: direction -> :class:`DirectionFit`.
        method: how the draws were obtained ("svi", "nuts", ...).
        grid: the controller grid the model is meant for (``to_table``'s default).
        meta: provenance: name, synthetic, description, source, tissue, exclusions.
    """

    fits: dict[str, DirectionFit]
    method: str
    grid: Grid = field(default_factory=Grid.paper)
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        for d in self.fits:
            if d not in DIRECTIONS:
                raise ValueError(f"fits: expected directions {DIRECTIONS}, got {d!r}")

    def fit(self, direction: str) -> DirectionFit:
        """The fit of one direction (``ValueError`` if absent)."""
        if direction not in self.fits:
            raise ValueError(
                f"direction: expected one of {tuple(self.fits)} (fitted), got {direction!r}"
            )
        return self.fits[direction]

    def log_prob(self, direction: str, f, depth_mm, stiffness_nm_per_rad) -> np.ndarray:
        """Plug-in log p(F | d, K) at the posterior mean, shape (n,). d NaN: no nodule."""
        fit = self.fit(direction)
        return np.asarray(
            log_prob(self._jnp(fit.point()), fit.spec, f, depth_mm, stiffness_nm_per_rad)
        )

    def predictive_log_prob(
        self, direction: str, f, depth_mm, stiffness_nm_per_rad, n_draws: int = 200
    ) -> np.ndarray:
        """Posterior-predictive log (1/S) sum_s p(F | d, K, theta_s), shape (n,)."""
        from jax.scipy.special import logsumexp

        fit = self.fit(direction)
        lp = batched_log_prob(fit.thinned(n_draws), fit.spec, f, depth_mm, stiffness_nm_per_rad)
        return np.asarray(logsumexp(lp, axis=0) - np.log(lp.shape[0]))

    @staticmethod
    def _jnp(p):
        import jax.numpy as jnp

        return {k: jnp.asarray(v) for k, v in p.items()}

    # -- netCDF --------------------------------------------------------------------------

    def to_datatree(self) -> xr.DataTree:
        """The file layout of the module docstring as an ``xarray.DataTree``."""
        g = self.grid
        root = xr.Dataset(
            coords={
                "grid_depth_mm": ("grid_depth_mm", np.asarray(g.depths)),
                "grid_stiffness_nm_per_rad": (
                    "grid_stiffness_nm_per_rad", np.asarray(g.stiffnesses)
                ),
            },
            attrs={
                "schema": SCHEMA,
                "schema_version": SCHEMA_VERSION,
                "method": self.method,
                "name": str(self.meta.get("name", "")),
                "synthetic": int(bool(self.meta.get("synthetic", False))),
                "description": str(self.meta.get("description", "")),
                "source": str(self.meta.get("source", "")),
                "tissue": str(self.meta.get("tissue", "")),
                "exclusions": json.dumps(list(self.meta.get("exclusions", ()))),
                "fit_info": json.dumps(self.meta.get("fit_info", {})),
                "grid_k_detect_nm_per_rad": g.k_detect,
                "grid_stiffness_range_nm_per_rad": list(g.stiffness_range),
            },
        )
        tree = {"/": root}
        for d, fit in self.fits.items():
            data = {}
            for name, a in fit.draws.items():
                dims = ["chain", "draw"] + [f"{name}_dim_{i}" for i in range(a.ndim - 2)]
                data[name] = (dims, np.asarray(a, np.float64))
            ds = xr.Dataset(data, attrs=fit.spec.to_attrs())
            if fit.n_obs is not None:
                ds["n_obs"] = fit.n_obs
            tree["/" + d] = ds
        return xr.DataTree.from_dict(tree)

    @classmethod
    def from_datatree(cls, dt: xr.DataTree, where: str = "model") -> FittedModel:
        """Inverse of :meth:`to_datatree`; checks the schema and its version."""
        a = dt.attrs
        if a.get("schema") != SCHEMA:
            raise ValueError(f"{where}: schema: expected {SCHEMA!r}, got {a.get('schema')!r}")
        version = a.get("schema_version")
        if isinstance(version, np.generic):
            version = version.item()
        if version is None or int(version) != SCHEMA_VERSION:
            raise ValueError(
                f"{where}: schema_version: expected {SCHEMA_VERSION}, got {version!r}"
            )
        try:
            grid = Grid(
                np.asarray(dt.dataset["grid_depth_mm"]),
                np.asarray(dt.dataset["grid_stiffness_nm_per_rad"]),
                k_detect=float(a["grid_k_detect_nm_per_rad"]),
                stiffness_range=tuple(np.ravel(a["grid_stiffness_range_nm_per_rad"])),
            )
            fits = {}
            for d in DIRECTIONS:
                if d not in dt.children:
                    continue
                ds = dt[d].to_dataset()
                spec = MixtureSpec.from_attrs(ds.attrs)
                draws = {n: np.asarray(ds[n].values) for n in site_shapes(spec)}
                n_obs = ds["n_obs"].load() if "n_obs" in ds else None
                fits[d] = DirectionFit(spec, draws, n_obs)
            meta = {
                "name": str(a.get("name", "")),
                "synthetic": bool(int(a.get("synthetic", 0))),
                "description": str(a.get("description", "")),
                "source": str(a.get("source", "")),
                "tissue": str(a.get("tissue", "")),
                "exclusions": tuple(loads(a.get("exclusions", "[]"), "attrs.exclusions")),
                "fit_info": loads(a.get("fit_info", "{}"), "attrs.fit_info"),
            }
        except KeyError as e:
            raise ValueError(f"{where}: missing field {e}") from e
        if not fits:
            raise ValueError(f"{where}: expected a group per direction {DIRECTIONS}, found none")
        return cls(fits, str(a.get("method", "")), grid, meta)


def write_netcdf(model: FittedModel, path: str | os.PathLike) -> None:
    """Write ``model`` to ``path`` (atomically: a temporary file, then a rename)."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    dt = model.to_datatree()
    encoding = {
        "/" + d: {n: {"zlib": True, "complevel": 4} for n in fit.draws}
        for d, fit in model.fits.items()
    }
    dt.to_netcdf(tmp, engine="h5netcdf", encoding=encoding)
    os.replace(tmp, path)


def read_netcdf(path: str | os.PathLike) -> FittedModel:
    """Read a model written by :func:`write_netcdf` (``ValueError`` if it is not one)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such model file")
    try:
        dt = xr.open_datatree(path, engine="h5netcdf")
    except (OSError, ValueError) as e:
        raise ValueError(f"{path}: not a jaxpalp likelihood-model netCDF file ({e})") from e
    with dt:
        dt = dt.load()
    return FittedModel.from_datatree(dt, where=str(path))
