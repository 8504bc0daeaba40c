"""The survey's offset likelihood as a table model: p_K(F, delta | d, u) fitted from an
offset campaign, saved as netCDF, and turned into the core's arrays.

:func:`fit_offset_table` takes the observations of an offset campaign (simulated:
:func:`jaxpalp.sim.offset_campaign.offset_campaign`; or measured on a rig with the same
protocol, ``jaxpalp calibrate --protocol offsets``: :mod:`jaxpalp.lab.offset_protocol`)
and estimates, per
direction, stiffness, calibrated depth and offset, the mean and standard deviation of
z = log(F + eps) (Gaussian moments, the sd shrunk toward the cell's neighbours in u and
floored), the fraction of windows whose maximum lies at the nodule, the background's and
the near windows' moments, and where a located maximum lies (median, 1.4826 MAD). The
table is the model (:class:`OffsetTable`); :meth:`OffsetTable.to_likelihood` interpolates
it linearly to the survey's depth grid and a common offset grid
(:class:`jaxpalp.survey.likelihood.OffsetLikelihood`).

File: netCDF (schema ``jaxpalp.offset_model``, version 1), one variable per table with
dimensions (direction, stiffness, depth, offset).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from jaxpalp.grid import DIRECTIONS

OFFSET_SCHEMA = "jaxpalp.offset_model"
OFFSET_SCHEMA_VERSION = 1
#: The shipped offset model (fitted on a simulated offset campaign).
DEFAULT_OFFSET_MODEL = "synthetic_offset_v1.nc"
#: The common offset grid (mm) of the core's arrays.
OFFSET_GRID_MM = np.arange(-24.0, 57.0, 2.0)
EPS_N = 0.01
#: Floor of the table's sd of z (a model-error allowance: the relief a line shares).
SD_FLOOR = 0.12
#: How to make a model with the offset axis (the message of a refusal).
HOW_TO_CALIBRATE = (
    "a survey needs a likelihood with the line's offset axis (schema "
    f"{OFFSET_SCHEMA!r}): use the shipped one (omit --model), make one in the simulator "
    "with `jaxpalp survey --calibrate-offsets M.nc`, or run the offset protocol on a rig "
    "(`jaxpalp calibrate --protocol offsets --out CAMPAIGN.nc`) and fit it with `jaxpalp fit "
    "--offsets CAMPAIGN.nc --out M.nc` (docs/survey.md, \"Calibrating the offset axis\")")


@dataclass(frozen=True)
class OffsetTable:
    """The fitted offset table (numpy; see the module docstring).

    Attributes:
        stiffnesses: (n_k,) Nm/rad.  depths_mm: (n_d,) calibrated depths.
        offsets_mm: {direction: (n_u,)} calibrated offsets (|u| for longitudinal).
        z_mean, z_sd, pi_loc: {direction: (n_k, n_d, n_u)}.
        bg_mean, bg_sd, near_mean, near_sd: (2, n_k).
        delta_bias_mm, delta_sd_mm: (2,).
        half_window_mm, cell_mm: the window and cell the campaign used.
        meta: provenance.
    """

    stiffnesses: np.ndarray
    depths_mm: np.ndarray
    offsets_mm: dict
    z_mean: dict
    z_sd: dict
    pi_loc: dict
    bg_mean: np.ndarray
    bg_sd: np.ndarray
    near_mean: np.ndarray
    near_sd: np.ndarray
    delta_bias_mm: np.ndarray
    delta_sd_mm: np.ndarray
    half_window_mm: float
    cell_mm: float
    meta: dict

    def to_likelihood(self, depths_mm, *, q_near: float = 0.1, outlier: float = 0.02,
                      dtype=None):
        """The core's :class:`jaxpalp.survey.likelihood.OffsetLikelihood` on ``depths_mm``
        (linear in depth and offset)."""
        import jax.numpy as jnp

        from jaxpalp.survey.likelihood import OffsetLikelihood

        depths = np.asarray(depths_mm, np.float64)
        g = OFFSET_GRID_MM
        n_k = self.stiffnesses.size
        zm = np.zeros((2, n_k, depths.size, g.size))
        zs = np.zeros_like(zm)
        pl = np.zeros((2, depths.size, g.size))
        reach = np.zeros((2, 2))
        sym = np.array([0.0, 1.0])
        for di, d in enumerate(DIRECTIONS):
            u = self.offsets_mm[d]
            reach[di] = (u.min(), u.max())

            def on_grid(t, _u=u):  # (..., n_dcal, n_u) -> (..., n_depth, n_grid)
                a = np.apply_along_axis(lambda r: np.interp(g, _u, r), -1, t)
                return np.apply_along_axis(lambda c: np.interp(depths, self.depths_mm, c), -2, a)

            zm[di] = on_grid(self.z_mean[d])
            zs[di] = on_grid(self.z_sd[d])
            pl[di] = on_grid(self.pi_loc[d].mean(axis=0))
        dt = dtype or jnp.result_type(float)
        f = lambda a: jnp.asarray(a, dt)  # noqa: E731
        return OffsetLikelihood(
            offsets_mm=f(g), stiffnesses=f(self.stiffnesses), depths_mm=f(depths),
            z_mean=f(zm), z_sd=f(zs), pi_loc=f(np.clip(pl, 0.0, 0.999)),
            bg_mean=f(self.bg_mean), bg_sd=f(self.bg_sd), near_mean=f(self.near_mean),
            near_sd=f(self.near_sd), delta_bias_mm=f(self.delta_bias_mm),
            delta_sd_mm=f(self.delta_sd_mm), reach_mm=f(reach), symmetric=f(sym),
            half_window_mm=f(self.half_window_mm), eps_n=f(EPS_N), q_near=f(q_near),
            outlier=f(outlier))


def _moments(z: np.ndarray) -> tuple[float, float, int]:
    z = z[np.isfinite(z)]
    if z.size == 0:
        return np.nan, np.nan, 0
    return float(z.mean()), float(z.std(ddof=1)) if z.size > 1 else np.nan, z.size


def fit_offset_table(obs, *, meta: dict | None = None) -> OffsetTable:
    """Fit the table from offset-campaign observations
    (:class:`jaxpalp.sim.offset_campaign.OffsetObservations` or the same fields).

    Raises:
        ValueError: naming the field, for a campaign without background windows, without
            nodule windows of a direction, or with a (direction, stiffness, depth, offset)
            cell without observations.
    """
    kind = np.asarray(obs.kind)
    di_all = np.asarray(obs.direction)
    k_all = np.asarray(obs.stiffness)
    z_all = np.log(np.maximum(np.asarray(obs.f_n, np.float64), 0.0) + EPS_N)
    dl_all = np.asarray(obs.delta_mm, np.float64)
    stiff = np.unique(k_all)
    depths = np.unique(np.asarray(obs.depth_mm)[kind == 0])
    n_k = stiff.size
    bg_m = np.zeros((2, n_k))
    bg_s = np.zeros((2, n_k))
    nr_m = np.zeros((2, n_k))
    nr_s = np.zeros((2, n_k))
    d_b = np.zeros(2)
    d_s = np.zeros(2)
    offs, zm, zs, pl = {}, {}, {}, {}
    for di, d in enumerate(DIRECTIONS):
        sel_d = di_all == di
        if not np.any(sel_d & (kind == 0)):
            raise ValueError(f"obs.direction: expected nodule windows of {d!r} sweeps")
        for ki, k in enumerate(stiff):
            s = sel_d & (k_all == k)
            m, sd, n = _moments(z_all[s & (kind == 2)])
            if n < 3:
                raise ValueError(f"obs.kind: expected background windows (kind 2) of {d} "
                                 f"sweeps at K = {k}, got {n}")
            bg_m[di, ki], bg_s[di, ki] = m, max(sd, SD_FLOOR)
            m, sd, n = _moments(z_all[s & (kind == 1)])
            nr_m[di, ki], nr_s[di, ki] = (m, max(sd, SD_FLOOR)) if n >= 3 else (bg_m[di, ki],
                                                                                 bg_s[di, ki])
        u_all = np.asarray(obs.offset_mm)
        u_levels = np.unique(u_all[sel_d & (kind == 0)])
        offs[d] = u_levels
        strong = sel_d & (kind == 0) & (z_all > bg_m[di].max() + 4 * bg_s[di].max())
        dl = dl_all[strong]
        if dl.size >= 5:
            d_b[di] = float(np.median(dl))
            d_s[di] = max(1.4826 * float(np.median(np.abs(dl - d_b[di]))), 0.3)
        else:
            d_b[di], d_s[di] = 0.0, 1.0
        zm[d] = np.zeros((n_k, depths.size, u_levels.size))
        zs[d] = np.zeros_like(zm[d])
        pl[d] = np.zeros_like(zm[d])
        for ki, k in enumerate(stiff):
            for j, dep in enumerate(depths):
                for i, u in enumerate(u_levels):
                    s = sel_d & (kind == 0) & (k_all == k) & (obs.depth_mm == dep) & (u_all == u)
                    m, sd, n = _moments(z_all[s])
                    if n < 2:
                        raise ValueError(f"obs: expected >= 2 nodule windows of {d} sweeps at "
                                         f"K = {k}, depth {dep} mm, offset {u} mm, got {n}")
                    zm[d][ki, j, i], zs[d][ki, j, i] = m, sd
        for j, dep in enumerate(depths):
            for i, u in enumerate(u_levels):
                # located maxima, pooled over the stiffness levels
                s = sel_d & (kind == 0) & (obs.depth_mm == dep) & (u_all == u)
                loc = np.abs(dl_all[s] - d_b[di]) <= 3 * d_s[di]
                pl[d][:, j, i] = (loc.sum() + 0.5) / (s.sum() + 1.0)
        # shrink each sd toward its offset neighbours' (a 3-point median), then floor it
        sdm = zs[d].copy()
        pad = np.pad(sdm, ((0, 0), (0, 0), (1, 1)), mode="edge")
        med = np.median(np.stack([pad[..., :-2], pad[..., 1:-1], pad[..., 2:]]), axis=0)
        zs[d] = np.maximum(0.5 * (sdm + med), SD_FLOOR)
    return OffsetTable(stiff, depths, offs, zm, zs, pl, bg_m, bg_s, nr_m, nr_s, d_b, d_s,
                       float(obs.half_window_mm), float(obs.cell_mm), dict(meta or {}))


def save_offset_table(t: OffsetTable, path: str | os.PathLike) -> None:
    """Write the table as netCDF (atomically)."""
    import xarray as xr

    path = Path(path)
    ds = xr.Dataset(attrs={"schema": OFFSET_SCHEMA, "schema_version": OFFSET_SCHEMA_VERSION,
                           "half_window_mm": t.half_window_mm, "cell_mm": t.cell_mm,
                           **{f"meta_{k}": str(v) for k, v in t.meta.items()}})
    ds = ds.assign_coords(stiffness=t.stiffnesses, depth=t.depths_mm,
                          direction=list(DIRECTIONS))
    for d in DIRECTIONS:
        c = f"offset_{d}"
        ds = ds.assign_coords({c: t.offsets_mm[d]})
        for name in ("z_mean", "z_sd", "pi_loc"):
            ds[f"{name}_{d}"] = (("stiffness", "depth", c), getattr(t, name)[d])
    for name in ("bg_mean", "bg_sd", "near_mean", "near_sd"):
        ds[name] = (("direction", "stiffness"), getattr(t, name))
    ds["delta_bias_mm"] = (("direction",), t.delta_bias_mm)
    ds["delta_sd_mm"] = (("direction",), t.delta_sd_mm)
    tmp = path.with_name(path.name + ".tmp")
    ds.to_netcdf(tmp, engine="h5netcdf")
    os.replace(tmp, path)


def load_offset_table(path: str | os.PathLike) -> OffsetTable:
    """Read a table written by :func:`save_offset_table`.

    Raises:
        FileNotFoundError: no such file.
        ValueError: not netCDF, or a netCDF file without the offset axis (a single-region
            likelihood model), with :data:`HOW_TO_CALIBRATE`.
    """
    from jaxpalp.io import open_netcdf

    path = Path(path)
    ds = open_netcdf(path, "model")
    if ds.attrs.get("schema") != OFFSET_SCHEMA:
        raise ValueError(f"{path}: model: expected the offset axis (schema {OFFSET_SCHEMA!r}), "
                         f"got schema {ds.attrs.get('schema', 'none')!r}; {HOW_TO_CALIBRATE}")
    if int(ds.attrs.get("schema_version", -1)) != OFFSET_SCHEMA_VERSION:
        raise ValueError(f"{path}: schema_version: expected {OFFSET_SCHEMA_VERSION}, got "
                         f"{ds.attrs.get('schema_version')}")
    g = lambda n: np.asarray(ds[n].values, np.float64)  # noqa: E731
    return OffsetTable(
        g("stiffness"), g("depth"), {d: g(f"offset_{d}") for d in DIRECTIONS},
        *({d: g(f"{n}_{d}") for d in DIRECTIONS} for n in ("z_mean", "z_sd", "pi_loc")),
        g("bg_mean"), g("bg_sd"), g("near_mean"), g("near_sd"), g("delta_bias_mm"),
        g("delta_sd_mm"), float(ds.attrs["half_window_mm"]), float(ds.attrs["cell_mm"]),
        {k[5:]: v for k, v in ds.attrs.items() if k.startswith("meta_")})


def load_default_offset_table() -> OffsetTable:
    """The shipped offset model (synthetic: fitted on simulated sweeps)."""
    with resources.as_file(resources.files("models.data").joinpath(DEFAULT_OFFSET_MODEL)) as p:
        return load_offset_table(p)
